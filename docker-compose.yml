# ARCAS on one site: a Zenoh router and one container per service, all from one project image.
# `docker compose up` (or `docker-compose up`) starts the same demo as `arcas up`: the simulator plays
# the paper's pedestrian / e-scooter scene as VLP-16 UDP packets into lidar_ingest, its headset wearer
# connects to tcp_gateway and calibrates by walking, and `view` prints services, background,
# calibration and live hazards (`docker compose logs -f view`).
# A real sensor: `docker compose up --scale simulator=0` — lidar_ingest listens on UDP 2368 either way.
# Set ARCAS_HEADSET_TOKEN (the simulated wearer's token, default arcas-demo) on a reachable machine,
# and real headsets' tokens in ARCAS_TCP_GATEWAY__TOKENS.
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

  # Where the site's cars, cyclists and pedestrians go, learned from the tracks (hazards predicts along it).
  paths:
    <<: *arcas-service
    command: ["arcas", "paths"]
    environment:
      ARCAS_PATHS__BUS__CONNECT: '["tcp/router:7447"]'
      ARCAS_PATHS__STATE_DIR: /var/lib/arcas/paths  # learned tracks survive a restart
    volumes:
      - arcas-state:/var/lib/arcas

  calibration:
    <<: *arcas-service
    command: ["arcas", "calibration"]
    environment:
      ARCAS_CALIBRATION__BUS__CONNECT: '["tcp/router:7447"]'
      ARCAS_CALIBRATION__STATE_DIR: /var/lib/arcas/calibration  # transforms survive a restart
    volumes:
      - arcas-state:/var/lib/arcas

  multi_headset_sync:
    <<: *arcas-service
    command: ["arcas", "multi_headset_sync"]
    environment:
      ARCAS_MULTI_HEADSET_SYNC__BUS__CONNECT: '["tcp/router:7447"]'

  # What each wearer is warned about (risk, TTC, box or arrow), on the bus for gateways and recordings.
  hazards:
    <<: *arcas-service
    command: ["arcas", "hazards"]
    environment:
      ARCAS_HAZARDS__BUS__CONNECT: '["tcp/router:7447"]'

  tcp_gateway:
    <<: *arcas-service
    command: ["arcas", "tcp_gateway"]
    environment:
      ARCAS_TCP_GATEWAY__BUS__CONNECT: '["tcp/router:7447"]'
      ARCAS_TCP_GATEWAY__TOKENS: '{"pedestrian": "${ARCAS_HEADSET_TOKEN:-arcas-demo}", "web": "${ARCAS_OBSERVER_TOKEN:-arcas-demo-observer}"}'
      ARCAS_TCP_GATEWAY__OBSERVERS: '["web"]'  # the web view watches wearers, read-only
      # The demo serves plain TCP. On a street, make certificates (`arcas certs init DIR --host ADDR`),
      # mount DIR and set ARCAS_TCP_GATEWAY__TLS_CERT / __TLS_KEY instead: tokens must not cross in clear.
      ARCAS_TCP_GATEWAY__ALLOW_PLAINTEXT: "${ARCAS_GATEWAY_ALLOW_PLAINTEXT:-true}"
    ports:
      - "7800:7800/tcp"  # headset protocol

  # The live view for the Foxglove app: open ws://HOST:8765 in it (docs/foxglove.md). Inside the
  # container it listens on every interface, so the published port is bound to the host's loopback.
  foxglove:
    <<: *arcas-service
    command: ["arcas", "foxglove"]
    environment:
      ARCAS_FOXGLOVE__BUS__CONNECT: '["tcp/router:7447"]'
      ARCAS_FOXGLOVE__HOST: 0.0.0.0
      ARCAS_FOXGLOVE__ALLOW_PLAINTEXT: "true"
    ports:
      - "127.0.0.1:8765:8765/tcp"  # Foxglove WebSocket protocol

  # The web view: open http://HOST:8080/ in a browser (the site from above, each wearer's view). It
  # watches wearers at the gateway as the observer `web`. Inside the container it listens on every
  # interface, so the published port is bound to the host's loopback.
  web:
    <<: *arcas-service
    command: ["arcas", "web"]
    environment:
      ARCAS_WEB__BUS__CONNECT: '["tcp/router:7447"]'
      ARCAS_WEB__LISTEN: 0.0.0.0:8080
      ARCAS_WEB__ALLOW_PLAINTEXT: "true"
      # A non-loopback address needs viewer tokens; in the container the page is reached through the
      # host's loopback only, so one demo viewer: http://127.0.0.1:8080/?viewer=demo&token=...
      ARCAS_WEB__TOKENS: '{"demo": "${ARCAS_WEB_TOKEN:-arcas-demo}"}'
      ARCAS_WEB__GATEWAY: tcp_gateway:7800
      ARCAS_WEB__GATEWAY_TOKEN: "${ARCAS_OBSERVER_TOKEN:-arcas-demo-observer}"
    ports:
      - "127.0.0.1:8080:8080/tcp"  # the page

  # The demo's LiDAR and headset wearer; not a service, not on the bus.
  simulator:
    <<: *arcas-service
    command:
      - arcas
      - sim
      - ped_scooter
      - --udp
      - lidar_ingest:2368
      - --loop
      - --headsets
      - tcp_gateway:7800
      - --headset-log
      - /var/lib/arcas/headsets.jsonl
    environment:
      ARCAS_HEADSET_TOKEN: ${ARCAS_HEADSET_TOKEN:-arcas-demo}
    volumes:
      - arcas-state:/var/lib/arcas
    depends_on:
      - lidar_ingest
      - tcp_gateway

  # The live panel of `arcas up`, one line per change.
  view:
    <<: *arcas-service
    command:
      - arcas
      - view
      - --connect
      - tcp/router:7447
      - --view
      - lines
      - --headset-log
      - /var/lib/arcas/headsets.jsonl
    volumes:
      - arcas-state:/var/lib/arcas

volumes:
  arcas-state:
