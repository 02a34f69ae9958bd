# The paper's scenario 2: a pedestrian crosses near a side road while a vehicle comes down the side road
# and turns through an ~80° curve, occluded by the building inside the curve, gradually entering the
# pedestrian's path. Speeds from the paper: pedestrian 1.1 ± 0.12 m/s, vehicle 6.5 ± 0.8 m/s
# (20-30 km/h). The paths cross near (10, 1.1) about 8 s after the start.
name: ped_vehicle
description: pedestrian vs vehicle from an occluded ~80° curved side road
ground: {z_m: 0.0, surface: asphalt}
shapes: articulated  # bodies, riders, cars with windows (`--shapes boxes`: the old boxes)
static:
  - {name: inner_block, center_m: [12.0, 23.0, 5.0], size_m: [26.0, 34.0, 10.0], surface: brick}
  - {name: parked_car, center_m: [-8.0, 20.0, 0.75], size_m: [4.5, 1.8, 1.5], yaw_deg: 90.0, surface: painted_metal}
  - {kind: pole, name: sign, position_m: [16.0, -3.0], radius_m: 0.06, height_m: 2.5}
sensors:
  - {id: vlp16, model: VLP-16, position_m: [-10.0, -6.0, 2.0], yaw_deg: 30.0, rpm: 600, return_mode: strongest, mixed_pixel_share: 0.3}
agents:
  - id: pedestrian
    kind: pedestrian
    wears_headset: true
    path_m: [[10.0, -8.0], [10.0, 5.0]]
    speed_mps: {mean: 1.1, sd: 0.12, min: 0.7, max: 1.6}
  - id: vehicle
    kind: car
    # straight down the side road, an 80° arc of radius 10 m about (6, 12), then straight on
    path_m: [[-4.0, 45.0], [-4.0, 12.0], [-3.85, 10.26], [-3.40, 8.58], [-2.66, 7.00], [-1.66, 5.57],
             [-0.43, 4.34], [1.00, 3.34], [2.58, 2.60], [4.26, 2.15], [24.0, -1.33], [45.0, -5.03]]
    speed_mps: {mean: 6.5, sd: 0.8, min: 5.0, max: 8.5}
    start_s: {mean: 0.2}
conflicts: [[pedestrian, vehicle]]
