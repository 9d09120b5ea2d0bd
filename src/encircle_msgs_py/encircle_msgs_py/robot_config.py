"""What one robot may know before the mission: its configuration, cut from a scenario by ``robot_config``.

A scenario is the whole experiment, truth included (the target's path and speed, the
obstacles, every robot's start pose, the seed of the world's noise). A robot gets only this:

* its own body, limits and start pose (the prior of its filter: its operator placed it);
* its own sensors' noise covariances (what the world draws its GPS, camera and motion noise
  with: the robot's calibration) and the initial states of its own random generators;
* the team manifest agreed before the mission: every robot's id, dynamics, body radius and
  speed/turn limits, not where they start;
* the mission parameters: dt, the map, the formation, consensus, cell, planner and control
  settings, and the noise settings its filter uses;
* the design bounds the user set (``design:`` in the scenario): the top speeds it assumes for
  the target and for every point obstacle.

``robot_config(scenario, robot_id)`` is the one place that copies these out of a scenario;
``encircle_agent`` never sees a ``Scenario``. The models are pydantic, frozen and forbid
unknown keys, like the scenario's: the sections the config shares with the scenario are the
same validated models, so a config written to YAML (``to_yaml``) loads back (``from_yaml``)
to an equal config, bit for bit, and a hand-edited file gets the scenario's clear errors.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import Field, ValidationError, model_validator

from .scenario.loader import ScenarioError, load_scenario, problems_from_validation
from .scenario.model import (
    CellSpec,
    ConsensusSpec,
    ControlSpec,
    DesignSpec,
    FormationSpec,
    MapSpec,
    PlannerSpec,
    PositiveFloat,
    RobotSpec,
    Scenario,
    Strict,
)
from .scenario.noise import RobotNoise, entity_rng, robot_noise

SCHEMA_VERSION = 1
CONFIG_FOLDER = "robot_configs"
"""The run folder's sub-folder of the robots' configuration files (``robot_<id>.yaml``)."""

Matrix = tuple[tuple[float, ...], ...]
U128 = Annotated[int, Field(ge=0, lt=2**128)]


class RobotConfigError(ValueError):
    """A robot configuration that cannot be used; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


class StreamState(Strict):
    """The initial state of one of the robot's numpy PCG64 generators (128-bit state and increment)."""

    state: U128
    inc: U128

    @classmethod
    def of(cls, rng: np.random.Generator) -> StreamState:
        s = rng.bit_generator.state["state"]
        return cls(state=int(s["state"]), inc=int(s["inc"]))

    def generator(self) -> np.random.Generator:
        """Return a fresh generator in this state (each call starts the stream over)."""
        bits = np.random.PCG64()
        bits.state = {"bit_generator": "PCG64", "state": {"state": self.state, "inc": self.inc},
                      "has_uint32": 0, "uinteger": 0}
        return np.random.Generator(bits)


class RandomStreams(Strict):
    """The robot's own random streams: the planner's search choices and its EKF's process noise."""

    planner: StreamState
    estimate_motion: StreamState
    """Used with ``noise.process_noise_on: estimate``: the w ~ N(0, Q) its prediction adds."""


def _matrix(m: np.ndarray) -> Matrix:
    return tuple(tuple(float(v) for v in row) for row in np.asarray(m, dtype=float))


class SensorNoise(Strict):
    """The robot's own noise covariances (``scenario.noise.robot_noise``)."""

    process: Matrix
    """Q per step: 2×2 (m²) for a linear robot, 3×3 (m², rad²) for a unicycle."""
    gps_m2: Matrix
    camera_m2: Matrix
    """R_CAM in the camera's frame."""

    @model_validator(mode="after")
    def _shapes(self) -> SensorNoise:
        for name, size in (("process", (2, 3)), ("gps_m2", (2,)), ("camera_m2", (2,))):
            m = getattr(self, name)
            if len(m) not in size or any(len(row) != len(m) for row in m):
                raise ValueError(f"{name} must be a square matrix of size {' or '.join(map(str, size))}")
        return self

    @classmethod
    def of(cls, noise: RobotNoise) -> SensorNoise:
        return cls(process=_matrix(noise.process), gps_m2=_matrix(noise.gps), camera_m2=_matrix(noise.camera))

    def matrices(self) -> RobotNoise:
        """Return the covariances as the filter takes them (numpy arrays)."""
        return RobotNoise(process=np.array(self.process, dtype=float), gps=np.array(self.gps_m2, dtype=float),
                          camera=np.array(self.camera_m2, dtype=float))


class TeammateSpec(Strict):
    """One robot of the team as the manifest lists it: no pose, no noise."""

    id: Annotated[int, Field(ge=1, le=999)]
    dynamics: Literal["linear", "unicycle"]
    radius_m: PositiveFloat
    max_speed_mps: PositiveFloat
    max_turn_rate_radps: PositiveFloat


class TeamManifest(Strict):
    """The team agreed before the mission, in ascending id order (the order of every consensus vector)."""

    robots: Annotated[tuple[TeammateSpec, ...], Field(min_length=1)]

    @model_validator(mode="after")
    def _ascending(self) -> TeamManifest:
        ids = [r.id for r in self.robots]
        if ids != sorted(set(ids)):
            raise ValueError(f"robot ids must be unique and ascending, got {ids}")
        return self

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(r.id for r in self.robots)


class NoiseSettings(Strict):
    """The noise convention's settings a robot's filter uses (its covariances are in ``SensorNoise``)."""

    convention: Literal["paper", "reference"]
    process_noise_on: Literal["truth", "estimate"]
    heading_prior_sigma_rad: PositiveFloat


class MissionSpec(Strict):
    """The mission parameters every robot of the team shares."""

    name: str
    dt_s: PositiveFloat
    map: MapSpec
    formation: FormationSpec
    consensus: ConsensusSpec
    cell: CellSpec
    planner: PlannerSpec
    control: ControlSpec
    noise: NoiseSettings

    @property
    def kp_per_s(self) -> float:
        return self.control.kp_per_s if self.control.kp_per_s is not None else 1.0 / self.dt_s


class RobotConfig(Strict):
    """Everything one robot may know (module docstring)."""

    schema_version: Literal[1] = SCHEMA_VERSION
    robot: RobotSpec
    """Its own body, limits and start pose (the prior of its filter)."""
    noise: SensorNoise
    random_streams: RandomStreams
    team: TeamManifest
    mission: MissionSpec
    design: DesignSpec

    @model_validator(mode="after")
    def _in_the_team(self) -> RobotConfig:
        if self.robot.id not in self.team.ids:
            raise ValueError(f"robot {self.robot.id} is not in the team manifest {list(self.team.ids)}")
        if len(self.noise.process) != (3 if self.robot.dynamics == "unicycle" else 2):
            raise ValueError(f"noise.process must be {3 if self.robot.dynamics == 'unicycle' else 2}×"
                             f"{3 if self.robot.dynamics == 'unicycle' else 2} for a {self.robot.dynamics} robot")
        return self

    @property
    def robot_id(self) -> int:
        return self.robot.id

    def to_yaml(self) -> str:
        """Return the config as YAML; ``from_yaml`` gives back an equal config (floats round-trip exactly)."""
        header = f"# Robot {self.robot_id}'s configuration for mission {self.mission.name!r}: what it knows.\n"
        return header + yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False, allow_unicode=True,
                                       default_flow_style=None, width=100)

    @classmethod
    def from_yaml(cls, text: str, source: str = "<text>") -> RobotConfig:
        """Parse and validate a config; raise ``RobotConfigError`` naming every bad field."""
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise RobotConfigError([f"{source}: YAML error: {' '.join(str(exc).split())}"]) from None
        if not isinstance(data, dict):
            raise RobotConfigError([f"{source}: (top level): not a mapping; allowed: a mapping with keys "
                                    f"{', '.join(cls.model_fields)}"])
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise RobotConfigError(problems_from_validation(source, exc, root=cls)) from None


def robot_config(scenario: Scenario, robot_id: int) -> RobotConfig:
    """Return what robot ``robot_id`` of ``scenario`` may know, and nothing else (module docstring)."""
    own = scenario.robot(robot_id)
    team = TeamManifest(robots=tuple(
        TeammateSpec(id=r.id, dynamics=r.dynamics, radius_m=r.radius_m, max_speed_mps=r.max_speed_mps,
                     max_turn_rate_radps=r.max_turn_rate_radps)
        for r in sorted(scenario.robots, key=lambda r: r.id)))
    noise = scenario.noise
    mission = MissionSpec(
        name=scenario.name, dt_s=scenario.dt_s, map=scenario.map, formation=scenario.formation,
        consensus=scenario.consensus, cell=scenario.cell, planner=scenario.planner, control=scenario.control,
        noise=NoiseSettings(convention=noise.convention, process_noise_on=noise.process_noise_on,
                            heading_prior_sigma_rad=noise.heading_prior_sigma_rad))
    # The robot's own streams, as their initial states: the seed itself (which also drives the
    # world's noise) stays with the world.
    streams = RandomStreams(planner=StreamState.of(entity_rng(scenario.seed, "agent", robot_id)),
                            estimate_motion=StreamState.of(entity_rng(scenario.seed, "estimate_motion", robot_id)))
    return RobotConfig(robot=own, noise=SensorNoise.of(robot_noise(scenario, robot_id)), random_streams=streams,
                       team=team, mission=mission, design=scenario.design)


def config_path(folder: str | Path, robot_id: int) -> Path:
    """Return where robot ``robot_id``'s config lives in a configs folder: ``robot_<id>.yaml``."""
    return Path(folder) / f"robot_{int(robot_id)}.yaml"


def write_robot_configs(scenario: Scenario, folder: str | Path, robot_ids: Iterable[int] | None = None) -> dict[int, Path]:
    """Write each robot's config to ``folder/robot_<id>.yaml``; return the paths by id."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for i in scenario.robot_ids if robot_ids is None else robot_ids:
        paths[i] = config_path(folder, i)
        paths[i].write_text(robot_config(scenario, i).to_yaml())
    return paths


def load_robot_config(path: str | Path) -> RobotConfig:
    """Read and validate one config file; raise ``RobotConfigError`` (unreadable or invalid)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotConfigError([f"{path}: cannot be read ({exc})"]) from None
    return RobotConfig.from_yaml(text, source=str(path))


def configs_from_scenario(path_or_name: str | Path, seed: int | None = None,
                          robot_ids: Iterable[int] | None = None) -> Mapping[int, RobotConfig]:
    """Load a scenario, cut the robots' configs from it and drop it (a robot node started by hand).

    Raise ``ScenarioError`` for a bad scenario, ``RobotConfigError`` for an id not in it.
    """
    scenario = load_scenario(path_or_name, seed=seed)
    ids = scenario.robot_ids if robot_ids is None else tuple(robot_ids)
    unknown = [i for i in ids if i not in scenario.robot_ids]
    if unknown:
        raise RobotConfigError([f"robot_id {unknown[0]} is not in scenario {scenario.name!r} "
                                f"(roster: {list(scenario.robot_ids)})"])
    return {i: robot_config(scenario, i) for i in ids}


__all__ = ["RobotConfig", "RobotConfigError", "TeamManifest", "TeammateSpec", "MissionSpec", "NoiseSettings",
           "SensorNoise", "RandomStreams", "StreamState", "robot_config", "write_robot_configs", "load_robot_config",
           "configs_from_scenario", "config_path", "CONFIG_FOLDER", "ScenarioError"]
