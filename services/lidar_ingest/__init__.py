"""lidar_ingest: Velodyne packets from UDP or a capture file, decoded into one point cloud per revolution."""
