"""calibration: automatic LiDAR-to-headset alignment from the wearer's walk."""
