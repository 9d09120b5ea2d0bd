"""The truth: bodies and dynamics, sensors, radio, collisions, metrics, the harness and the world node."""
