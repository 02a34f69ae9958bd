# Ordinary traffic at a T-junction, in which nobody's path comes within 3 m of the wearer's: what a
# warning system must stay quiet through (`arcas eval-ttc` counts its false alerts per hour here).
# The main road runs east-west (westbound lane y = -1.75, eastbound y = -5.25, kerbs at 0 and -7);
# a side road leaves it northwards between x = 0 and 7 (southbound lane x = 1.75, northbound 5.25),
# between two buildings. The wearer walks east along the south pavement (y = -9.5), past the
# junction's foot: cars coming down the side road head straight at it until they turn, right or left,
# 8 m short of it. Cars and cyclists pass beside and behind the wearer (cyclists 3.5 m off, in the
# eastbound lane's kerb side), pedestrians walk both ways 3.5 m beyond the wearer (a wide plaza),
# and a car pulls up and waits at the north kerb. One trial: 60 s of this traffic.
name: no_conflict
description: an hour of ordinary traffic at a T-junction, nobody's path within 3 m of the wearer's
ground: {z_m: 0.0, surface: asphalt}
shapes: articulated
static:
  - {name: west_block, center_m: [-20.0, 16.0, 6.0], size_m: [36.0, 26.0, 12.0], surface: brick}
  - {name: east_block, center_m: [27.0, 16.0, 6.0], size_m: [36.0, 26.0, 12.0], surface: concrete}
  - {kind: pole, name: street_light, position_m: [-6.0, -7.6], radius_m: 0.1, height_m: 5.0}
  - {kind: pole, name: sign, position_m: [14.0, -7.6], radius_m: 0.06, height_m: 2.5}
sensors:
  - {id: vlp16, model: VLP-16, position_m: [9.0, -16.0, 3.0], yaw_deg: 90.0, rpm: 600, return_mode: strongest, mixed_pixel_share: 0.3}
agents:
  - id: wearer
    kind: pedestrian
    wears_headset: true
    path_m: [[-30.0, -9.5], [36.0, -9.5]]
    speed_mps: {mean: 1.2, sd: 0.15, min: 0.9, max: 1.6}
  - id: waiting_car
    kind: car
    # pulls in to the north kerb west of the junction and waits there
    path_m: [[45.0, -1.75], [-6.0, -1.75], [-10.0, -0.95], [-16.0, -0.95]]
    speed_mps: {mean: 8.0, sd: 1.0, min: 6.0, max: 10.0}
    start_s: {mean: 8.0, sd: 5.0, min: 0.0, max: 20.0}
traffic:
  - {id: east, kind: car, path_m: [[-50.0, -5.25], [50.0, -5.25]], speed_mps: {mean: 11.0, sd: 1.5, min: 8.0, max: 14.0}, every_s: 14.0, min_gap_s: 2.0}
  - {id: west, kind: car, path_m: [[50.0, -1.75], [-50.0, -1.75]], speed_mps: {mean: 11.0, sd: 1.5, min: 8.0, max: 14.0}, every_s: 14.0, min_gap_s: 2.0}
  # down the side road, then right (west) or left (east): straight on, they would reach the wearer
  - {id: south_right, kind: car, path_m: [[1.75, 45.0], [1.75, 4.25], [-4.25, -1.75], [-50.0, -1.75]], speed_mps: {mean: 7.0, sd: 1.0, min: 5.0, max: 9.0}, every_s: 24.0, min_gap_s: 3.0}
  - {id: south_left, kind: car, path_m: [[1.75, 45.0], [1.75, 2.0], [8.0, -5.25], [50.0, -5.25]], speed_mps: {mean: 7.0, sd: 1.0, min: 5.0, max: 9.0}, every_s: 30.0, min_gap_s: 3.0}
  # from the main road into the side road
  - {id: east_left, kind: car, path_m: [[-50.0, -5.25], [-1.0, -5.25], [5.25, 1.0], [5.25, 45.0]], speed_mps: {mean: 7.0, sd: 1.0, min: 5.0, max: 9.0}, every_s: 40.0, min_gap_s: 3.0}
  - {id: west_right, kind: car, path_m: [[50.0, -1.75], [9.0, -1.75], [5.25, 2.0], [5.25, 45.0]], speed_mps: {mean: 7.0, sd: 1.0, min: 5.0, max: 9.0}, every_s: 40.0, min_gap_s: 3.0}
  - {id: cyclist_east, kind: cyclist, wears_headset: true, path_m: [[-45.0, -6.0], [45.0, -6.0]], speed_mps: {mean: 5.0, sd: 0.8, min: 3.5, max: 7.0}, every_s: 30.0, min_gap_s: 3.0}
  - {id: cyclist_west, kind: cyclist, path_m: [[45.0, -1.0], [-45.0, -1.0]], speed_mps: {mean: 5.0, sd: 0.8, min: 3.5, max: 7.0}, every_s: 40.0, min_gap_s: 3.0}
  - {id: walker_east, kind: pedestrian, path_m: [[-35.0, -13.0], [40.0, -13.0]], speed_mps: {mean: 1.3, sd: 0.2, min: 0.8, max: 1.8}, every_s: 25.0, min_gap_s: 4.0}
  - {id: walker_west, kind: pedestrian, wears_headset: true, path_m: [[40.0, -13.0], [-35.0, -13.0]], speed_mps: {mean: 1.3, sd: 0.2, min: 0.8, max: 1.8}, every_s: 25.0, min_gap_s: 4.0}
