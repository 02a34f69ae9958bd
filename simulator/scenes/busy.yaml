# A busier intersection for tracking: four pedestrians (one walking along the sidewalk, never in
# conflict), a cyclist and two cars crossing, a parked car, poles and corner buildings.
name: busy
description: several pedestrians, a cyclist and two crossing cars; one pedestrian never conflicts
ground: {z_m: 0.0, slope_x: 0.01, surface: asphalt}
shapes: articulated  # bodies, riders, cars with windows (`--shapes boxes`: the old boxes)
static:
  - {name: ne_building, center_m: [30.0, 30.0, 6.0], size_m: [30.0, 30.0, 12.0], surface: brick}
  - {name: nw_building, center_m: [-30.0, 30.0, 5.0], size_m: [30.0, 30.0, 10.0], surface: concrete}
  - {name: se_building, center_m: [30.0, -30.0, 4.0], size_m: [30.0, 30.0, 8.0], surface: glass}
  - {name: parked_car, center_m: [-15.0, -6.5, 0.75], size_m: [4.5, 1.8, 1.5], surface: painted_metal}
  - {kind: pole, position_m: [-5.0, -5.0], radius_m: 0.1, height_m: 5.0}
  - {kind: pole, position_m: [5.0, 5.0], radius_m: 0.1, height_m: 5.0}
  - {kind: pole, position_m: [5.0, -5.0], radius_m: 0.08, height_m: 3.0}
sensors:
  - {id: vlp16, model: VLP-16, position_m: [-8.0, -8.0, 2.0], yaw_deg: 45.0, rpm: 600, return_mode: strongest, mixed_pixel_share: 0.3}
agents:
  - {id: car_east, kind: car, path_m: [[-45.0, -2.0], [45.0, -2.0]], speed_mps: {mean: 8.0, sd: 0.5}}
  - {id: car_south, kind: car, path_m: [[2.0, 45.0], [2.0, -45.0]], speed_mps: {mean: 7.0, sd: 0.5},
     start_s: {mean: 0.5}}
  - {id: cyclist_west, kind: cyclist, path_m: [[35.0, 2.0], [-35.0, 2.0]], speed_mps: {mean: 4.5, sd: 0.4}}
  - {id: ped_a, kind: pedestrian, wears_headset: true, path_m: [[-6.0, -10.0], [-6.0, 10.0]],
     speed_mps: {mean: 1.3, sd: 0.1}}
  - {id: ped_b, kind: pedestrian, path_m: [[-10.0, 6.0], [10.0, 6.0]], speed_mps: {mean: 1.2, sd: 0.1}}
  - {id: ped_c, kind: pedestrian, path_m: [[8.0, 12.0], [8.0, -12.0]], speed_mps: {mean: 1.1, sd: 0.1},
     start_s: {mean: 3.0}}
  - {id: ped_sidewalk, kind: pedestrian, path_m: [[-20.0, -12.0], [20.0, -12.0]], speed_mps: {mean: 1.4, sd: 0.1}}
conflicts: [[car_east, car_south], [ped_a, car_east], [ped_b, car_south]]
