# Road users who move as recorded ones did: 15 at any time, each replaying a real pedestrian or
# cyclist (VRU: moving, starting, stopping, waiting; ETH/UCY crowds) drawn per seed from the
# trajectory folder (--trajectories DIR; default ../shared/testdata/trajectories beside the checkout).
# An intersection's corners are buildings; parked cars and poles inside hide some of them at times.
# The road users are shaped (bodies, riders on bicycles) and the sensor returns mixed pixels at edges.
name: real_motion
description: 15 recorded pedestrians and cyclists at a time round one VLP-16, with occluders
ground: {z_m: 0.0, surface: asphalt}
static:
  - {name: ne_building, center_m: [40.0, 40.0, 6.0], size_m: [30.0, 30.0, 12.0], surface: brick}
  - {name: nw_building, center_m: [-40.0, 40.0, 5.0], size_m: [30.0, 30.0, 10.0], surface: concrete}
  - {name: sw_building, center_m: [-40.0, -40.0, 7.0], size_m: [30.0, 30.0, 14.0], surface: concrete}
  - {name: se_building, center_m: [40.0, -40.0, 4.0], size_m: [30.0, 30.0, 8.0], surface: glass}
  - {name: parked_car_w, center_m: [-14.0, -6.0, 0.75], size_m: [4.5, 1.8, 1.5], surface: painted_metal}
  - {name: parked_car_e, center_m: [17.0, 6.5, 0.75], size_m: [4.5, 1.8, 1.5], yaw_deg: 5.0, surface: painted_metal}
  - {name: van_n, center_m: [4.0, 19.0, 1.1], size_m: [5.5, 2.1, 2.2], yaw_deg: 90.0, surface: painted_metal}
  - {kind: pole, position_m: [-6.0, -6.0], radius_m: 0.1, height_m: 5.0}
  - {kind: pole, position_m: [6.0, 6.0], radius_m: 0.1, height_m: 5.0}
  - {kind: pole, position_m: [9.0, -9.0], radius_m: 0.15, height_m: 3.0}
sensors:
  - {id: vlp16, model: VLP-16, position_m: [0.0, 0.0, 3.0], rpm: 600, return_mode: strongest, mixed_pixel_share: 0.3}
shapes: articulated
recorded:
  concurrent: 15
  horizon_s: 60.0
  ring_m: [4.0, 28.0]
