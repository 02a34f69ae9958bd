"""detector: dynamic objects out of each LiDAR revolution."""
