"""The ARCAS services, one package each; ``python -m services.<name>`` or ``arcas <name>`` runs one."""

SERVICE_NAMES = (
    "lidar_ingest",
    "detector",
    "tracker",
    "paths",
    "calibration",
    "multi_headset_sync",
    "hazards",
    "tcp_gateway",
    "foxglove",
    "web",
)
