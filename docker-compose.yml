# ARCAS on one site: a Zenoh router and one container per service, all from one project image.
# `docker compose up` (or `docker-compose up`) starts it; `arcas up` runs the same wiring without Docker.
# Scale a stage across edge boxes by running its container elsewhere with the router's endpoint in
# ARCAS_<SERVICE>__BUS__CONNECT.

x-arcas-service: &arcas-service
  image: arcas:latest
  restart: unless-stopped
  depends_on:
    - router

services:
  router:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    # The image's entrypoint runs zenohd with these arguments; `arcas router` reads the same file.
    command: ["-c", "/etc/arcas/zenoh-router.json5"]
    volumes:
      - ./config/zenoh-router.json5:/etc/arcas/zenoh-router.json5:ro
    ports:
      - "7447:7447/tcp"

  lidar_ingest:
    <<: *arcas-service
    build: .
    command: ["arcas", "lidar_ingest"]
    environment:
      ARCAS_LIDAR_INGEST__BUS__CONNECT: '["tcp/router:7447"]'
    ports:
      - "2368:2368/udp"  # Velodyne data packets
      - "8308:8308/udp"  # Velodyne position packets

  detector:
    <<: *arcas-service
    command: ["arcas", "detector"]
    environment:
      ARCAS_DETECTOR__BUS__CONNECT: '["tcp/router:7447"]'

  tracker:
    <<: *arcas-service
    command: ["arcas", "tracker"]
    environment:
      ARCAS_TRACKER__BUS__CONNECT: '["tcp/router:7447"]'

  calibration:
    <<: *arcas-service
    command: ["arcas", "calibration"]
    environment:
      ARCAS_CALIBRATION__BUS__CONNECT: '["tcp/router:7447"]'

  multi_headset_sync:
    <<: *arcas-service
    command: ["arcas", "multi_headset_sync"]
    environment:
      ARCAS_MULTI_HEADSET_SYNC__BUS__CONNECT: '["tcp/router:7447"]'

  tcp_gateway:
    <<: *arcas-service
    command: ["arcas", "tcp_gateway"]
    environment:
      ARCAS_TCP_GATEWAY__BUS__CONNECT: '["tcp/router:7447"]'
    ports:
      - "7800:7800/tcp"  # headset protocol
