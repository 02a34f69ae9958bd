# The tracker's settings for KITTI tracking (arcas track --format kitti --config config/tracker-kitti.yaml).
# Every other setting is the service's default. What differs, and why:
# - KITTI is recorded from a driving car. What the service adds to the paper's filter assumes a fixed
#   sensor: a car's velocity held to its box's heading (relative to a moving sensor the velocity is not
#   along the body) and μ raised while innovations keep one sign (the ego car's own braking and turning
#   show as such runs for every track at once). The paper's constant-velocity filter alone does better.
# - The box's yaw: the track's course is relative motion here, so the detection's yaw is published.
# - A new track's velocity spread: oncoming cars are 20–30 m/s relative to the sensor; with the
#   service's 5 m/s a second detection more than ~1.8 m from the first fell outside the gate, and no
#   car faster than ~18 m/s was ever confirmed. A fixed sensor's detections are denser in time and a
#   wider spread there let young tracks take a neighbour's detection, which the class check now stops.
paper_filter: true
# - No id given back after a gap (recall_s 0): positions are in the moving car's frame, so where a
#   deleted track was says nothing of where its object is a second later.
recall_s: 0.0
course_heading_min_speed_mps: .inf
initial_velocity_sd_mps:
  pedestrian: 5.0
  cyclist: 8.0
  car: 15.0
# - Cars confirm on 2 hits (pedestrians and cyclists keep 3): the detector's cars are rarely false, and
#   each hit waited for is a box missed at the start of every car's track.
# - σ 0.25 m for cars: the detector's car centres are further off than our own detector's, and a tighter
#   gate broke tracks that a wider one kept.
confirm_hits_by_class:
  car: 2
noise:
  car: {lam_m: 0.05, mu_mps: 0.45, sigma_m: 0.25}
