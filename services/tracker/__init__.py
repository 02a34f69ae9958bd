"""tracker: the Kalman multi-target tracker that fuses detections into site-frame tracks."""
