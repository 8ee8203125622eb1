"""Person motion, sensor error models and board byte-stream simulation (numpy only)."""
