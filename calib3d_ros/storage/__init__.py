"""Calibration files and rosbag2 input/output."""
