# The secure site: `docker compose -f docker-compose.yml -f docker-compose.secure.yml up`.
# Mutual TLS on the bus and access control by certificate (config/zenoh-router-secure.json5): each
# service may put only its own outputs, `view` (the operator) only reads. Make the certificates first,
# with the router's and the gateway's names: `arcas certs init certs --host router --host tcp_gateway
# --host ADDR` (ADDR: where headsets reach the gateway). They enter the containers as secrets.
# Not run here (no Docker engine); validated with `docker-compose ... config -q` in the tests.

services:
  router:
    command:
      - -c
      - /etc/arcas/zenoh-router-secure.json5
      - --cfg=transport/link/tls/root_ca_certificate:"/run/secrets/ca.pem"
      - --cfg=transport/link/tls/listen_certificate:"/run/secrets/router.pem"
      - --cfg=transport/link/tls/listen_private_key:"/run/secrets/router.key"
      - --cfg=transport/link/tls/enable_mtls:true
    volumes:
      - ./config/zenoh-router-secure.json5:/etc/arcas/zenoh-router-secure.json5:ro
    secrets: [ca.pem, router.pem, router.key]

  lidar_ingest:
    environment:
      ARCAS_LIDAR_INGEST__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_LIDAR_INGEST__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_LIDAR_INGEST__BUS__TLS_CERT: /run/secrets/lidar_ingest.pem
      ARCAS_LIDAR_INGEST__BUS__TLS_KEY: /run/secrets/lidar_ingest.key
    secrets: [ca.pem, lidar_ingest.pem, lidar_ingest.key]

  detector:
    environment:
      ARCAS_DETECTOR__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_DETECTOR__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_DETECTOR__BUS__TLS_CERT: /run/secrets/detector.pem
      ARCAS_DETECTOR__BUS__TLS_KEY: /run/secrets/detector.key
    secrets: [ca.pem, detector.pem, detector.key]

  tracker:
    environment:
      ARCAS_TRACKER__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_TRACKER__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_TRACKER__BUS__TLS_CERT: /run/secrets/tracker.pem
      ARCAS_TRACKER__BUS__TLS_KEY: /run/secrets/tracker.key
    secrets: [ca.pem, tracker.pem, tracker.key]

  paths:
    environment:
      ARCAS_PATHS__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_PATHS__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_PATHS__BUS__TLS_CERT: /run/secrets/paths.pem
      ARCAS_PATHS__BUS__TLS_KEY: /run/secrets/paths.key
    secrets: [ca.pem, paths.pem, paths.key]

  calibration:
    environment:
      ARCAS_CALIBRATION__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_CALIBRATION__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_CALIBRATION__BUS__TLS_CERT: /run/secrets/calibration.pem
      ARCAS_CALIBRATION__BUS__TLS_KEY: /run/secrets/calibration.key
    secrets: [ca.pem, calibration.pem, calibration.key]

  multi_headset_sync:
    environment:
      ARCAS_MULTI_HEADSET_SYNC__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_MULTI_HEADSET_SYNC__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_MULTI_HEADSET_SYNC__BUS__TLS_CERT: /run/secrets/multi_headset_sync.pem
      ARCAS_MULTI_HEADSET_SYNC__BUS__TLS_KEY: /run/secrets/multi_headset_sync.key
    secrets: [ca.pem, multi_headset_sync.pem, multi_headset_sync.key]

  hazards:
    environment:
      ARCAS_HAZARDS__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_HAZARDS__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_HAZARDS__BUS__TLS_CERT: /run/secrets/hazards.pem
      ARCAS_HAZARDS__BUS__TLS_KEY: /run/secrets/hazards.key
    secrets: [ca.pem, hazards.pem, hazards.key]

  tcp_gateway:
    environment:
      ARCAS_TCP_GATEWAY__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_TCP_GATEWAY__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_TCP_GATEWAY__BUS__TLS_CERT: /run/secrets/tcp_gateway.pem
      ARCAS_TCP_GATEWAY__BUS__TLS_KEY: /run/secrets/tcp_gateway.key
    secrets: [ca.pem, tcp_gateway.pem, tcp_gateway.key]

  foxglove:
    environment:
      ARCAS_FOXGLOVE__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_FOXGLOVE__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_FOXGLOVE__BUS__TLS_CERT: /run/secrets/foxglove.pem
      ARCAS_FOXGLOVE__BUS__TLS_KEY: /run/secrets/foxglove.key
    secrets: [ca.pem, foxglove.pem, foxglove.key]

  web:
    environment:
      ARCAS_WEB__BUS__CONNECT: '["tls/router:7447"]'
      ARCAS_WEB__BUS__TLS_CA: /run/secrets/ca.pem
      ARCAS_WEB__BUS__TLS_CERT: /run/secrets/web.pem
      ARCAS_WEB__BUS__TLS_KEY: /run/secrets/web.key
    secrets: [ca.pem, web.pem, web.key]

  view:
    command:
      - arcas
      - view
      - --connect
      - tls/router:7447
      - --secure
      - /run/secrets
      - --view
      - lines
      - --headset-log
      - /var/lib/arcas/headsets.jsonl
    secrets: [ca.pem, operator.pem, operator.key]

secrets:
  ca.pem:
    file: ./certs/ca.pem
  router.pem:
    file: ./certs/router.pem
  router.key:
    file: ./certs/router.key
  operator.pem:
    file: ./certs/operator.pem
  operator.key:
    file: ./certs/operator.key
  lidar_ingest.pem:
    file: ./certs/lidar_ingest.pem
  lidar_ingest.key:
    file: ./certs/lidar_ingest.key
  detector.pem:
    file: ./certs/detector.pem
  detector.key:
    file: ./certs/detector.key
  tracker.pem:
    file: ./certs/tracker.pem
  tracker.key:
    file: ./certs/tracker.key
  paths.pem:
    file: ./certs/paths.pem
  paths.key:
    file: ./certs/paths.key
  calibration.pem:
    file: ./certs/calibration.pem
  calibration.key:
    file: ./certs/calibration.key
  multi_headset_sync.pem:
    file: ./certs/multi_headset_sync.pem
  multi_headset_sync.key:
    file: ./certs/multi_headset_sync.key
  hazards.pem:
    file: ./certs/hazards.pem
  hazards.key:
    file: ./certs/hazards.key
  tcp_gateway.pem:
    file: ./certs/tcp_gateway.pem
  tcp_gateway.key:
    file: ./certs/tcp_gateway.key
  foxglove.pem:
    file: ./certs/foxglove.pem
  foxglove.key:
    file: ./certs/foxglove.key
  web.pem:
    file: ./certs/web.pem
  web.key:
    file: ./certs/web.key
