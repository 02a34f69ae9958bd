# Two roadside LiDARs covering one corner from opposite sides, for setting up a site: `arcas survey`
# (each sensor's height and tilt) and `arcas register` (the second sensor's pose relative to the first)
# are tested on it, and `arcas up --site-file` runs it with both sensors. The sensor `south` is mounted
# a little off level. A pedestrian (with a headset) crosses where both sensors see it (each stands 9 m
# back from the walk: a VLP-16 3.6 m up cannot see a walker within about 7 m); a cyclist passes. The
# road users are shaped (each sensor sees the near half of a round body from its own side).
name: two_sensors
description: one corner seen by two VLP-16s from opposite sides
ground: {z_m: 0.0, surface: asphalt}
shapes: articulated
static:
  - {name: corner_building, center_m: [-18.0, 16.0, 5.0], size_m: [24.0, 20.0, 10.0], surface: brick}
  - {name: shop_front, center_m: [14.0, 17.0, 3.0], size_m: [16.0, 6.0, 6.0], surface: concrete}
  - {name: low_wall, center_m: [12.0, -15.0, 0.6], size_m: [18.0, 0.4, 1.2], yaw_deg: 10.0, surface: concrete}
  - {name: kiosk, center_m: [-9.0, -10.0, 1.3], size_m: [2.5, 2.0, 2.6], yaw_deg: 25.0, surface: metal}
  - {name: parked_van, center_m: [-13.0, 6.5, 1.1], size_m: [5.2, 2.0, 2.2], yaw_deg: 0.0, surface: painted_metal}
  - {kind: pole, name: light_ne, position_m: [4.0, 4.5], radius_m: 0.12, height_m: 6.0}
  - {kind: pole, name: light_sw, position_m: [-4.5, -4.0], radius_m: 0.12, height_m: 6.0}
  - {kind: pole, name: sign, position_m: [8.0, -5.5], radius_m: 0.05, height_m: 2.5}
sensors:
  - {id: north, model: VLP-16, position_m: [-4.0, 8.0, 3.6], yaw_deg: -40.0, rpm: 600, return_mode: strongest}
  - {id: south, model: VLP-16, position_m: [10.0, -10.0, 4.1], yaw_deg: 130.0, roll_deg: 1.2, pitch_deg: -2.0, rpm: 600, return_mode: strongest}
agents:
  - id: pedestrian
    kind: pedestrian
    wears_headset: true
    path_m: [[-10.0, -1.0], [12.0, -1.0]]
    speed_mps: {mean: 1.2, sd: 0.1, min: 0.9, max: 1.5}
  - id: cyclist
    kind: cyclist
    path_m: [[2.0, 28.0], [2.0, -20.0]]
    speed_mps: {mean: 4.0, sd: 0.3, min: 3.5, max: 4.5}
    start_s: {mean: 4.0, sd: 0.5, min: 3.0, max: 5.0}
