"""calib3d_ros: continuous IMU calibration from natural motion, for ROS 2 Jazzy."""

__version__ = '0.1.0'
