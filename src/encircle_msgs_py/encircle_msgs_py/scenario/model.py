"""The scenario schema: every field a scenario file may hold, with the paper's defaults.

A scenario is the whole experiment: the world reads it to build the truth; a robot never
sees it, only its own configuration cut from it (``encircle_msgs_py.robot_config``). Both
live in ``encircle_msgs_py`` (which both sides may import) and not in the world package: a
robot must never depend on the package that owns the truth.

Models are pydantic v2, frozen, and forbid unknown keys, so a typo in a file is an error that
names the field. Units are in the field names (``_m``, ``_s``, ``_mps``, ``_rad``, ``_radps``).
Cross-field rules (overlaps, polygons, ranges that depend on other fields) live in
``validation.py``; loading and error formatting in ``loader.py``.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

# Paper §II-A, §IV-A and docs/original_implementation.md §1.1.
TARGET_SPEED_MPS = 20.0 / 3.6  # 5.556 m/s
OBSTACLE_SPEED_MPS = 10.0 / 3.6  # 2.778 m/s

Point = tuple[float, float]
PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Strict(BaseModel):
    """Base for every scenario model: frozen, no unknown keys, no NaN."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class MapSpec(Strict):
    """The rectangular map; everything must stay inside it (docs/original_implementation.md §1.1: ±50 m)."""

    x_min_m: FiniteFloat = -50.0
    x_max_m: FiniteFloat = 50.0
    y_min_m: FiniteFloat = -50.0
    y_max_m: FiniteFloat = 50.0


class EndSpec(Strict):
    """When the run ends: at the end of the target's path, or after a fixed duration."""

    kind: Literal["path_end", "duration"] = "path_end"
    duration_s: PositiveFloat | None = None
    """Required for ``duration``; for ``path_end`` an optional upper bound."""


class NoiseSpec(Strict):
    """Sensor and motion noise.

    ``paper``: independent axes with the stated σ (σ_GPS 3 m, σ_model 0.5 m per step,
    σ_CAM 0.3 m). ``reference``: the original code's random covariances A·Aᵀ with
    A_ij ~ U(−0.5, 0.5)·σ/3, drawn per robot from the seed (docs/original_implementation.md §1.3, §13).
    Any σ left unset takes the convention's value.
    """

    convention: Literal["paper", "reference"] = "paper"
    gps_sigma_m: PositiveFloat = 3.0
    model_sigma_m: NonNegativeFloat = 0.5
    model_sigma_theta_rad: NonNegativeFloat = math.radians(5.0) / 3.0
    """Heading process noise per step; the paper gives none, the reference uses (5°/3)·√U."""
    camera_sigma_m: PositiveFloat = 0.3
    heading_prior_sigma_rad: PositiveFloat = 1.0
    """Prior σ of a unicycle's heading (P0 = I as in the paper §IV-A2)."""
    process_noise_on: Literal["truth", "estimate"] = "truth"
    """Where the process noise w ~ N(0, Q) enters. ``truth``: the world adds it to the true
    motion (paper eq. 1–2, docs/original_implementation.md §11.1). ``estimate``: the truth executes the command
    exactly and each robot adds w to its own EKF prediction, as the original code that made
    the paper's figures did (docs/original_implementation.md §4.2). Unset: ``truth`` under ``reference`` noise
    (σ ≈ 0.07 m per step) and ``estimate`` under ``paper`` noise, whose σ_model = 0.5 m per
    step on the truth would be ~5 m/s of random motion that no cell can bound (docs/safety.md)."""

    @model_validator(mode="before")
    @classmethod
    def _process_noise_follows_convention(cls, data):
        if isinstance(data, dict) and data.get("process_noise_on") is None:
            truth = data.get("convention", "paper") == "reference"
            data = {**data, "process_noise_on": "truth" if truth else "estimate"}
        return data


class RobotSpec(Strict):
    """One robot as written in the file (paper §IV-A1)."""

    id: Annotated[int, Field(ge=1, le=999)]
    dynamics: Literal["linear", "unicycle"] = "linear"
    position_m: Point
    heading_rad: FiniteFloat = 0.0
    radius_m: Annotated[float, Field(ge=0.2, le=0.4)] = 0.3
    """Body radius δ in [0.2, 0.4] m."""
    max_speed_mps: PositiveFloat = 2.0 * TARGET_SPEED_MPS
    """v_max; validated against the target speed: 1 ≤ v_max / v_target ≤ 2.5 (eq. 7)."""
    max_turn_rate_radps: PositiveFloat = 1.3
    comm_range_m: PositiveFloat = 12.0
    camera_range_m: PositiveFloat = 12.0


class RobotGeneratorSpec(Strict):
    """Robots drawn from the seed: positions uniform in a region, at least ``min_spacing_m`` apart."""

    count: Annotated[int, Field(ge=1, le=200)]
    region: tuple[float, float, float, float]
    """(x_min, y_min, x_max, y_max) in metres."""
    unicycle_share: Annotated[float, Field(ge=0.0, le=1.0)] = 0.3
    radius_range_m: tuple[float, float] = (0.2, 0.4)
    speed_ratio_range: tuple[float, float] = (1.0, 2.5)
    """v_max / v_target drawn uniformly in this range."""
    max_turn_rate_radps: PositiveFloat = 1.3
    comm_range_m: PositiveFloat = 12.0
    camera_range_m: PositiveFloat = 12.0
    min_spacing_m: PositiveFloat = 1.5
    first_id: Annotated[int, Field(ge=1)] = 1
    target_path_clearance_m: NonNegativeFloat = 0.0
    """Keep every robot at least δ + this from the first ``target_path_lookahead_s`` of the
    target's path (0: only the target's start point is kept clear). A robot drawn on the path
    just ahead of the target, boxed in by its teammates, has no way out: a unicycle heading
    across the path cannot turn and clear it in the few tenths of a second before the target
    arrives."""
    target_path_lookahead_s: NonNegativeFloat = 2.0


class WaypointPath(Strict):
    """A polyline the target follows at constant speed."""

    kind: Literal["waypoints"] = "waypoints"
    waypoints_m: Annotated[list[Point], Field(min_length=2)]
    loop: bool = False


class ParametricPath(Strict):
    """A closed or straight path given by a shape."""

    kind: Literal["circle", "figure_eight", "line"]
    center_m: Point = (0.0, 0.0)
    radius_m: PositiveFloat = 10.0
    """Circle radius, or the half-width of a figure-eight's lobes."""
    heading_rad: FiniteFloat = 0.0
    """Direction of a line; orientation of a figure-eight's long axis."""
    length_m: PositiveFloat = 40.0
    """Length of a line path."""
    laps: PositiveFloat = 1.0
    """How many times a circle or figure-eight is run before the path ends."""


class TargetSpec(Strict):
    """The moving target: a kinematic point that ignores obstacles (docs/original_implementation.md §10.1)."""

    path: Annotated[WaypointPath | ParametricPath, Field(discriminator="kind")]
    speed_mps: PositiveFloat = TARGET_SPEED_MPS
    start_delay_s: NonNegativeFloat = 0.0


class PunctualObstacleSpec(Strict):
    """A point obstacle: static, random walk (docs/original_implementation.md §10.2) or a scripted path."""

    id: Annotated[int, Field(ge=1, le=9999)]
    position_m: Point
    motion: Literal["static", "random_walk", "path"] = "static"
    speed_mps: NonNegativeFloat = OBSTACLE_SPEED_MPS
    hold_steps: Annotated[int, Field(ge=1)] = 11
    """A random walk keeps its heading this many steps."""
    waypoints_m: list[Point] | None = None
    """For ``path``: the polyline, run back and forth."""


class ExtendedObstacleSpec(Strict):
    """A polygon obstacle (wall, box, any simple shape)."""

    id: Annotated[int, Field(ge=1, le=9999)]
    name: str = ""
    polygon_m: Annotated[list[Point], Field(min_length=3)]


class FormationSpec(Strict):
    """The encirclement circle (paper §IV-E3)."""

    radius_m: PositiveFloat = 3.0
    tolerance_m: PositiveFloat | None = None
    """ε; None means R/2."""

    @property
    def tolerance(self) -> float:
        return self.tolerance_m if self.tolerance_m is not None else self.radius_m / 2.0


class ConsensusSpec(Strict):
    """Distributed WLS consensus (paper §III-B, §IV-C; docs/original_implementation.md §5)."""

    method: Literal["mdw", "metropolis", "flooding"] = "mdw"
    """``flooding`` (beyond the paper): relay the step's measurements until every robot holds its
    component's, then solve the centralised WLS locally; exact, stopping from what each robot
    holds (docs/radio.md), and ``rounds``, ``warmup_rounds`` and ``covariance`` do not apply to
    it. ``metropolis`` learns each robot's degree in a hello round first (rounds + 1 rounds)."""
    rounds: Annotated[int, Field(ge=0, le=1000)] = 50
    covariance: Literal["corrected", "faithful"] = "corrected"
    """``faithful`` keeps the average-information covariance (|G|× too large, docs/original_implementation.md §11.3)."""
    warmup_rounds: Annotated[int, Field(ge=0, le=1000)] = 10
    unseen_robot_inflation: Annotated[float, Field(ge=1.0)] = 5.0
    unseen_target_inflation: Annotated[float, Field(ge=1.0)] = 10.0
    saturation_m2: PositiveFloat = 1.0e6


class CellSpec(Strict):
    """Safe cell construction (paper §IV-D, eq. 10–14)."""

    coverage_factor: NonNegativeFloat = 3.0
    coverage_convention: Literal["paper", "reference"] = "reference"
    """``paper``: λ = κ·√λmax (3σ); ``reference``: λ = √(κ·λmax) (docs/original_implementation.md §1.3). Unset in a
    scenario: the noise convention's (the paper's σ with the paper's 3σ, the original code's
    covariances with its √3σ)."""
    compensate_moving_generators: bool = True
    """Shift the target and the point obstacles by their largest one-step displacement at the design
    bounds' speeds (``design``: the robot knows no true speed)."""
    body_compensation: Literal["scalar", "faithful_vector"] = "scalar"
    """``faithful_vector`` reproduces the unicycle v_max vector bug (docs/original_implementation.md §6.2c, §11.5)."""
    closing_radius_m: PositiveFloat | None = None
    """R_s; None means R_cam / 2."""
    detection_bound: bool = True
    """Beyond the paper: a robot seen this step also bounds the cell by its camera detection,
    relative to x̂ (no λ_P pull), besides its fused block. It guards against an unconverged
    consensus (50 robots) and against blocks whose uncertainty exceeds the distance (the
    paper's σ: the fused half-plane then flips and points anywhere). False: the paper's cell."""
    target_bound: Literal["detection", "both"] = "detection"
    """Beyond the paper, with ``detection_bound``: how a target seen this step bounds the cell.
    ``detection`` (the default; its record on generated scenes is in docs/benchmark.md): by its detection alone, relative to x̂, with the camera's covariance (and the
    robot's own one-step drift as the cell's margin): x̂'s error cancels in a relative measurement, and so does θ̂'s (the
    world seen from x̂ and the unicycle's command are turned alike), so the fused block's
    λ_T + 2λ_P pull would only hold the robot, and with it the goal of eq. 15, off the circle.
    ``both``: the detection (with the heading's part) and the fused block, the cell never larger
    than the paper's. Unseen, the target bounds the cell by its fused block either way."""
    obstacle_margin: Literal["relative", "paper"] = "relative"
    """How far an extended obstacle is inflated. ``paper``: δ + λ_P + λ_CAM (§IV-D), with the
    inflation scaled down in tenths while x̂ lies inside it (docs/original_implementation.md §6.5), which lets a
    robot with a large λ_P touch the obstacle. ``relative`` (beyond the paper): the outline is
    this step's camera view placed at x̂, so x̂'s error cancels: δ + λ_CAM + λ(Q) (the truth's
    drift over one step at κσ, when process noise is on the truth), and while x̂ is inside that
    margin the inflation is the current distance: the robot may not come nearer. Punctual
    obstacles are then seen from x̂ too: their camera covariance (and drift), no λ_P pull."""
    outline_memory_steps: Annotated[int, Field(ge=1, le=1000)] = 10
    """Beyond the paper: the boundary samples the camera reports are averaged over about this
    many steps while they stay in view, in the robot's own frame moved by its own commands,
    associated by position (encircle_agent/outlines.py, docs/camera.md); the inflation still
    covers one measurement. 1: this step's samples only (the paper)."""
    retreat_from_margin: bool = True
    """Beyond the paper: while x̂ lies inside an extended obstacle's margin, or inside the margin a
    teammate's detection this step leaves (the drift carried two robots that close), the goal
    is taken in the part of the cell outside it, so the robot steps out again. Without it the cell only
    keeps the robot from coming nearer, and under truth drift each step's drift inward is kept."""


class PlannerSpec(Strict):
    """High-level planner (paper §IV-E, eq. 15–17, Algorithm 1)."""

    xi: PositiveFloat = 10.0
    beyond_weight: Annotated[float, Field(gt=0.0, le=1.0)] = 1.0e-2
    lost_threshold_m2: PositiveFloat = 1.0e3
    """Search when λmax(C_T) exceeds this (docs/original_implementation.md §7.1 uses 1000 m² per axis)."""
    found_threshold_m2: PositiveFloat = 1.0e2
    """Leave search only once λmax(C_T) falls below this (hysteresis, docs/original_implementation.md §11.11)."""
    search_method: Literal["paper", "predicted"] = "predicted"
    """``predicted`` (beyond the paper, ``encircle_agent/search.py``): search at the robot's last
    usable fused target estimate moved on by its fitted velocity, then round it, kept within radio
    reach of the teammates it still hears; the paper's search until it first held the target.
    ``paper``: head for a random far corner of the cell, a new one every ``search_hold_steps``
    (§IV-E1), which scatters a lost team out of radio range (docs/benchmark.md)."""
    detour: bool = True
    """Beyond the paper (``encircle_agent/detour.py``): while a stretch of obstacle boundary the
    robot's camera sees hides its reach goal (the target) or its search point, head for the end
    of that boundary it can pass instead of the goal itself, the shorter way round, keeping the
    side it chose. False: the paper, whose goal then waits at the obstacle's face."""
    search_hold_steps: Annotated[int, Field(ge=1)] = 21
    search_sigma_m: PositiveFloat = 1.0 / math.sqrt(2.0)
    search_near_max_fraction: Annotated[float, Field(gt=0.0, le=1.0)] = 0.95
    spacing_sigma_m: PositiveFloat = 1.0 / math.sqrt(2.0)
    neighbour_max_variance_m2: PositiveFloat = 4.0
    """A robot counts as a spacing neighbour only if its block's λmax is below this."""
    teammate_timeout_steps: Annotated[int, Field(ge=1, le=100000)] = 20
    """A teammate counts as a spacing neighbour only while it was heard (its own packet, or
    news of it relayed by the team) or seen by the robot's camera within this many steps; a
    robot learns that a teammate is gone only this way (docs/radio.md). At the start every
    teammate counts for this long."""
    grid_resolution_m: PositiveFloat = 0.2
    keep_hysteresis_m: NonNegativeFloat = 1.0
    """Beyond the paper: a robot in keep mode leaves it only beyond R ± (ε + this), so noise at the
    band's edge (eq. 17) does not toggle keep and reach every few steps; 0 is the paper. At 1 m
    (the default) the unicycles of ``table3_mixed`` switch 1.6–1.8 times per 10 s instead of
    2.1–3.2 (docs/algorithms.md)."""
    evade_radius_m: NonNegativeFloat = 1.2
    """Beyond the paper: closer than this to the target estimate, head for the cell's point
    farthest from it (the target ignores robots). Below the keep band's R − ε; 0 disables."""


class ControlSpec(Strict):
    """Low-level control (paper §IV-F, eq. 18–22)."""

    kp_per_s: PositiveFloat | None = None
    """Proportional gain; None means 1/dt, the largest allowed (eq. 19)."""
    unicycle_speed_weighting: Literal["cosine", "none"] = "cosine"
    """eq. 21's cos γ (reversing allowed) or the unweighted variant of Fig. 7b (``paper`` controller)."""
    unicycle_controller: Literal["arc", "paper"] = "arc"
    """How a unicycle turns its goal into (v, ω). ``arc`` (the default, beyond the paper,
    ``control.unicycle_arc_velocity``): the arc whose path over ``unicycle_arc_horizon_s`` best
    follows the goal moving with the target, with a penalty on changing ω, so the turn rate
    neither saturates nor chatters; its first step is clipped to the cell along the axis, and
    inside an obstacle's margin leaving it comes first. ``paper``: eq. 21–22 with the cell check
    of factors 1.0 … 0 (and, inside a margin, the same step out, ``control.retreat_speed``)."""
    unicycle_arc_horizon_s: PositiveFloat = 0.5
    """The ``arc`` controller's look-ahead; at least one step."""
    target_avoidance_horizon_s: NonNegativeFloat = 1.0
    """Beyond the paper (``encircle_agent/evade.py``): predict the target and the point obstacles
    in sight straight on over this horizon and, if the command would bring the robot within a
    mover's δ + λ + v·dt, take the in-cell command with the largest worst slack. 0 disables it
    (the paper's controller). A unicycle looks further ahead by the steps of a quarter turn at
    ω_max beyond the first (1.1 s at 1.3 rad/s and 10 Hz): it can leave a mover's path only once
    its axis is turned."""


class RadioSpec(Strict):
    """The range-limited radio (paper §II-A)."""

    packet_loss: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.0
    """Probability that a link is down for a whole step, i.i.d. per directed link."""


class CameraSpec(Strict):
    """The stereo camera: a 360° sensor (docs/original_implementation.md §3)."""

    occlusion: bool = True
    """Hide point detections behind extended obstacles (beyond the paper, docs/architecture.md).
    Extended obstacles' boundaries are always seen in line of sight only (docs/camera.md)."""
    sample_spacing_m: PositiveFloat = 2.0
    """Longest gap between two samples of an extended obstacle's visible boundary along an edge;
    the stretch's ends and corners are always samples. Half the default is 3.3σ of the paper's
    camera noise, so a robot's boundary memory rarely takes a sample for its neighbour (docs/camera.md)."""


class DesignSpec(Strict):
    """Design bounds the user sets for the robots: what they assume, never read from the truth.

    A robot does not know how fast the target or a point obstacle really moves; it plans
    with these bounds (cell compensation, mover avoidance, the cap of a mover's velocity
    fit). A run whose truth exceeds them is outside the design envelope and says so in its
    ``metrics.json`` and output (docs/robot_config.md).
    """

    assumed_target_max_speed_mps: NonNegativeFloat = TARGET_SPEED_MPS
    """The target's top speed the robots assume: the paper's 20 km/h (§II-A)."""
    assumed_obstacle_max_speed_mps: NonNegativeFloat = OBSTACLE_SPEED_MPS
    """Every point obstacle's top speed the robots assume: 10 km/h, 0.278 m per 0.1 s step, the
    speed of the dynamic obstacles in the original code's runs (the paper states none)."""


class MetricsSpec(Strict):
    """How the paper's metrics are computed (eq. 23; docs/original_implementation.md §9, §11.14)."""

    pairing: Literal["same_time", "one_step_offset"] = "same_time"
    distance_filter: Literal["in_range", "all"] = "in_range"
    """``in_range``: μ_distance only while the target is within R_c (paper §V-E); ``all``: the tables' way."""
    encircle_spacing_threshold_rad: PositiveFloat = 0.35


class Scenario(Strict):
    """A whole scenario file."""

    name: str = "unnamed"
    description: str = ""
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    dt_s: PositiveFloat = 0.1
    end: EndSpec = EndSpec()
    map: MapSpec = MapSpec()
    noise: NoiseSpec = NoiseSpec()
    robots: list[RobotSpec] = Field(default_factory=list)
    robot_generator: RobotGeneratorSpec | None = None
    target: TargetSpec
    punctual_obstacles: list[PunctualObstacleSpec] = Field(default_factory=list)
    extended_obstacles: list[ExtendedObstacleSpec] = Field(default_factory=list)
    formation: FormationSpec = FormationSpec()
    consensus: ConsensusSpec = ConsensusSpec()
    cell: CellSpec = CellSpec()
    planner: PlannerSpec = PlannerSpec()
    control: ControlSpec = ControlSpec()
    radio: RadioSpec = RadioSpec()
    camera: CameraSpec = CameraSpec()
    design: DesignSpec = DesignSpec()
    metrics: MetricsSpec = MetricsSpec()

    @model_validator(mode="before")
    @classmethod
    def _coverage_follows_noise(cls, data):
        """Fill ``cell.coverage_convention`` from ``noise.convention`` when the file leaves it out."""
        if not isinstance(data, dict):
            return data
        cell, noise = data.get("cell"), data.get("noise")
        if not (cell is None or isinstance(cell, dict)) or (cell or {}).get("coverage_convention") is not None:
            return data
        if isinstance(noise, NoiseSpec):
            convention = noise.convention
        elif noise is None or isinstance(noise, dict):
            convention = (noise or {}).get("convention", "paper")
        else:
            return data
        if convention not in ("paper", "reference"):
            return data  # NoiseSpec reports it
        return {**data, "cell": {**(cell or {}), "coverage_convention": convention}}

    @property
    def robot_ids(self) -> tuple[int, ...]:
        """The roster, in ascending id order (the order of every consensus vector)."""
        return tuple(sorted(r.id for r in self.robots))

    def robot(self, robot_id: int) -> RobotSpec:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(f"no robot with id {robot_id} (roster: {list(self.robot_ids)})")

    @property
    def kp_per_s(self) -> float:
        return self.control.kp_per_s if self.control.kp_per_s is not None else 1.0 / self.dt_s
