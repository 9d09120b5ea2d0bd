"""The truth: bodies and dynamics, sensors, radio, collisions, metrics, and the world node that serves them."""
