"""The scenario contract: schema, validation, loading and seeded noise."""

from .loader import ScenarioError, available_scenarios, load_scenario, resolved_yaml
from .model import Scenario
from .noise import RobotNoise, entity_rng, robot_noise

__all__ = [
    "Scenario",
    "RobotNoise",
    "entity_rng",
    "robot_noise",
    "load_scenario",
    "ScenarioError",
    "resolved_yaml",
    "available_scenarios",
]
