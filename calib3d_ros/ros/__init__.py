"""Thin rclpy nodes and the message <-> array conversions they share."""
