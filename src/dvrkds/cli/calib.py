"""`dvrkds calib ...`: camera calibration files."""
