# The simulated corner of simulator/scenes/two_sensors.yaml as a site: two VLP-16s, written by
#   arcas sim two_sensors --sensor north --out north.pcap --duration 4
#   arcas sim two_sensors --sensor south --out south.pcap --duration 4
#   arcas survey north.pcap --sensor north --out site.yaml            (north's height and tilt)
#   arcas register --sensor north=north.pcap --sensor south=south.pcap --out site.yaml
# The site frame here is north's levelled frame (north at the origin, yaw 0); `sim://two_sensors` makes
# each sensor that sensor of the simulated scene. `arcas up --site-file config/sites/two_sensors.yaml`.
site: corner
origin: {latitude_deg: 48.1372, longitude_deg: 11.5756, altitude_m: 519.0, bearing_deg: 0.0}
sensors:
  - id: north
    model: VLP-16
    source: sim://two_sensors
    pose: {x_m: 0.0, y_m: 0.0, z_m: 3.59982, roll_deg: -0.00012, pitch_deg: 0.00023, yaw_deg: 0.0}
  - id: south
    model: VLP-16
    source: sim://two_sensors
    pose: {x_m: 22.29074, y_m: -4.79244, z_m: 4.09894, roll_deg: 1.19814, pitch_deg: -2.00036, yaw_deg: 169.99281}
zones:
  - {name: crossing, polygon_m: [[2.0, -6.0], [14.0, -6.0], [14.0, 2.0], [2.0, 2.0]]}
gateway: {max_data_age_s: 0.4}
