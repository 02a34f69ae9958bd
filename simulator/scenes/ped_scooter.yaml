# The paper's scenario 1: a pedestrian and an e-scooter rider approach one intersection from orthogonal
# directions; the scooter emerges from a fully occluded 90° corner (a building fills the quadrant
# between the two approaches). Speeds from the paper: pedestrian 1.2 ± 0.15 m/s, scooter 3.2 ± 0.4
# m/s (10-15 km/h). Both reach the expected intersection point (0, 0) about 10 s after the start.
name: ped_scooter
description: pedestrian vs e-scooter at a fully occluded 90° corner
ground: {z_m: 0.0, surface: asphalt}
shapes: articulated  # bodies, riders, cars with windows (`--shapes boxes`: the old boxes)
static:
  - {name: corner_building, center_m: [-20.75, 20.75, 4.0], size_m: [38.5, 38.5, 8.0], surface: brick}
  - {name: far_wall, center_m: [20.0, -14.0, 1.5], size_m: [30.0, 0.4, 3.0], surface: concrete}
  - {kind: pole, name: street_light, position_m: [3.5, 3.5], radius_m: 0.1, height_m: 5.0}
sensors:
  - {id: vlp16, model: VLP-16, position_m: [6.0, -6.0, 2.0], yaw_deg: 135.0, rpm: 600, return_mode: strongest, mixed_pixel_share: 0.3}
agents:
  - id: pedestrian
    kind: pedestrian
    wears_headset: true
    path_m: [[-12.0, 0.0], [10.0, 0.0]]
    speed_mps: {mean: 1.2, sd: 0.15, min: 0.7, max: 1.8}
  - id: scooter
    kind: scooter
    path_m: [[0.0, 32.0], [0.0, -12.0]]
    speed_mps: {mean: 3.2, sd: 0.4, min: 2.5, max: 4.2}
conflicts: [[pedestrian, scooter]]
