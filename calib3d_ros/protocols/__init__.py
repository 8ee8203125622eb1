"""Board wire protocols and chip count conversions (pure Python, no rclpy)."""
