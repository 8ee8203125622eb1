"""Calibration estimators: ellipsoid fits, uncertainty, online calibrators (numpy/scipy only)."""
