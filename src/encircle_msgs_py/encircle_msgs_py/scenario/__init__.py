"""The scenario contract: schema, validation, loading and seeded noise."""

from .model import Scenario
from .noise import RobotNoise, entity_rng, robot_noise

__all__ = ["Scenario", "RobotNoise", "entity_rng", "robot_noise"]
