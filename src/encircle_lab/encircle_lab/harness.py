"""The in-process harness: the world core and N agent cores in one loop, no ROS.

It runs exactly the lockstep of docs/architecture.md — sense, consensus rounds over an in-memory
radio that obeys the world's link table, cell/plan/command, integrate — so a scenario and
seed give the same trajectories here and through the ROS system. It is the fast path for
many-seed experiments and for the tests that reproduce the paper.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from encircle_agent.agent import Agent, run_team_consensus
from encircle_msgs_py.records import AgentReport, Command, ConsensusPacket, LinkTable
from encircle_msgs_py.robot_config import robot_config
from encircle_msgs_py.scenario import Scenario
from encircle_world.metrics import add_loss_metrics
from encircle_world.trajectory_log import TRAJECTORY_FIELDS, TrajectoryLog
from encircle_world.world import World


class InMemoryRadio:
    """A shared mailbox: every packet sent is delivered to the robots linked to its sender.

    The radio medium of the harness: it alone holds the step's link table; each agent is
    handed only the packets delivered to it (docs/radio.md).
    """

    def __init__(self) -> None:
        self._links: LinkTable | None = None
        self._mail: dict[tuple[int, int], dict[int, ConsensusPacket]] = {}
        self.packets_sent = 0

    def set_links(self, links: LinkTable) -> None:
        self._links = links
        self._mail.clear()

    def send(self, packet: ConsensusPacket) -> None:
        self._mail.setdefault((packet.step, packet.round), {})[packet.sender_id] = packet
        self.packets_sent += 1

    def endpoint(self, robot_id: int) -> RadioEndpoint:
        return RadioEndpoint(self, robot_id)

    def deliver(self, receiver: int, step: int, round_: int) -> dict[int, ConsensusPacket]:
        assert self._links is not None
        box = self._mail.get((step, round_), {})
        return {s: box[s] for s in self._links.senders_to(receiver) if s in box}

    def senders(self) -> dict[int, tuple[int, ...]]:
        """Return, per robot, whom it hears this step (for ``run_team_consensus``, which delivers all)."""
        assert self._links is not None
        return {i: self._links.senders_to(i) for i in self._links.robot_ids}


@dataclass
class RadioEndpoint:
    """One robot's view of the in-memory radio (the agent core's ``Radio`` interface)."""

    network: InMemoryRadio
    robot_id: int

    def send(self, packet: ConsensusPacket) -> None:
        self.network.send(packet)

    def receive(self, step: int, round: int) -> Mapping[int, ConsensusPacket]:
        return self.network.deliver(self.robot_id, step, round)


class HarnessObserver:
    """Watch a harness run step by step; override what you need (the recorder, experiments)."""

    def start(self, world: World, agents: Mapping[int, Agent]) -> None:
        """Called once, before step 0."""

    def consensus_started(self, world: World, agents: Mapping[int, Agent]) -> None:
        """Called every step after the live agents' ``begin_step``, before consensus round 0."""

    def step_done(self, world: World, reports: Mapping[int, AgentReport], commands: Mapping[int, Command]) -> None:
        """Called every step after ``World.apply`` (the truth is then at t_{k+1})."""


@dataclass
class HarnessResult:
    """Everything a harness run produced, in roster order."""

    scenario: Scenario
    robot_ids: tuple[int, ...]
    times_s: np.ndarray  # (T+1,)
    positions_m: np.ndarray  # (T+1, N, 2) true
    headings_rad: np.ndarray  # (T+1, N) true, NaN for linear robots
    target_m: np.ndarray  # (T+1, 2) true
    obstacles_m: np.ndarray  # (T+1, M, 2) true punctual obstacles
    estimates_m: np.ndarray  # (T, N, 2) EKF
    estimate_cov: list[list[np.ndarray]]  # [T][N] EKF covariance
    target_estimates_m: np.ndarray  # (T, N, 2)
    target_cov: np.ndarray  # (T, N, 2, 2)
    modes: list[list[str]]  # [T][N]
    goals_m: np.ndarray  # (T, N, 2)
    cells: list[list[np.ndarray]]  # [T][N] polygon vertices (V, 2)
    commands: np.ndarray  # (T, N, 3): linear x, linear y, angular z
    min_clearance_m: np.ndarray  # (T,)
    metrics: dict
    packets_sent: int
    reports: list[dict[int, AgentReport]] = field(default_factory=list, repr=False)

    def trajectories(self) -> dict[str, np.ndarray]:
        """Return what ``trajectories.npz`` holds (the world node writes the same arrays, ``TrajectoryLog``)."""
        return {name: getattr(self, name) for name in TRAJECTORY_FIELDS}


def run_harness(scenario: Scenario, progress: Callable[[World, Mapping[int, str]], None] | None = None,
                keep_reports: bool = False, max_steps: int | None = None,
                observer: HarnessObserver | None = None, failures: Mapping[int, int] | None = None) -> HarnessResult:
    """Run ``scenario`` to its end and return the trajectories, estimates and metrics.

    ``failures`` maps a robot id to the step at which it fails (as the world declares a silent
    robot failed: it stops and stays a body and an obstacle).
    """
    world = World(scenario)
    ids = world.robot_ids
    agents = {i: Agent(robot_config(scenario, i)) for i in ids}  # each robot knows only its own config
    radio = InMemoryRadio()
    endpoints = {i: radio.endpoint(i) for i in ids}
    rec = _Recorder(world)
    step_limit = max_steps if max_steps is not None else 10**9
    observer = observer if observer is not None else HarnessObserver()
    observer.start(world, agents)
    while not world.done and world.step < step_limit:
        for i, step in (failures or {}).items():
            if step == world.step:
                world.fail(i)
        gps, detections, links = world.sense()
        live = [i for i in ids if i in world.live_ids]
        radio.set_links(links)
        for i in live:
            agents[i].begin_step(world.step, world.t_s, gps.get(i), detections.get(i))
        observer.consensus_started(world, agents)
        if not any(agents[i].flooding for i in live):
            # Averaging: every linked packet is delivered, so all robots' rounds run as array
            # operations at once, with the per-robot arithmetic (same bits as the ROS nodes).
            radio.packets_sent += run_team_consensus([agents[i] for i in live], radio.senders())
        # Lockstep rounds: everyone sends round r, then everyone absorbs round r. A flooding
        # robot's done packet is its last (it absorbs no more); finished robots send nothing.
        while not all(agents[i].consensus_finished for i in live):
            running = [i for i in live if not agents[i].consensus_finished]
            for i in running:
                endpoints[i].send(agents[i].consensus_packet())
            for i in running:
                a = agents[i]
                if not a.consensus_finished:
                    a.consensus_absorb(endpoints[i].receive(world.step, a.consensus_round))
        commands: dict[int, Command] = {}
        reports: dict[int, AgentReport] = {}
        for i in live:
            commands[i], reports[i] = agents[i].finish_step()
        rec.before_apply(world.step, reports)
        for i, r in reports.items():
            world.metrics.smoothness.record_mode(i, r.mode)  # mode_switches_per_10s
        if keep_reports:
            rec.reports.append(reports)
        world.apply(commands)
        rec.log.step_done(commands)
        observer.step_done(world, reports, commands)
        if progress is not None:
            progress(world, {i: r.mode for i, r in reports.items()})
    # The robots' reported modes are the harness's to add: the world's own metrics see only the truth.
    metrics = add_loss_metrics(world.metrics.summary(), rec.modes, ids, scenario.dt_s)
    return rec.result(scenario, metrics, radio.packets_sent)


class _Recorder:
    """The harness's log: the trajectories (``TrajectoryLog``, as the world node's) and the agents' reports."""

    def __init__(self, world: World) -> None:
        self.ids = world.robot_ids
        self.log = TrajectoryLog(world)
        self.reports: list[dict[int, AgentReport]] = []
        self.est_cov: list[list[np.ndarray]] = []
        self.tgt_cov: list[np.ndarray] = []
        self.modes: list[list[str]] = []
        self.cells: list[list[np.ndarray]] = []

    def before_apply(self, step: int, reports: Mapping[int, AgentReport]) -> None:
        n = len(self.ids)
        tgt_cov = np.full((n, 2, 2), np.nan)
        modes, cells, covs = [], [], []
        for k, i in enumerate(self.ids):
            r = reports.get(i)
            if r is None:
                modes.append("failed")
                cells.append(np.zeros((0, 2)))
                covs.append(np.full((2, 2), np.nan))
                continue
            self.log.output("estimates_m", step, i, r.estimate.position_m)
            self.log.output("target_estimates_m", step, i, r.target.position_m)
            self.log.output("goals_m", step, i, r.goal_m)
            covs.append(r.estimate.covariance)
            tgt_cov[k] = r.target.covariance_m2
            modes.append(r.mode)
            cells.append(r.cell_m)
        self.est_cov.append(covs)
        self.tgt_cov.append(tgt_cov)
        self.modes.append(modes)
        self.cells.append(cells)

    def result(self, scenario: Scenario, metrics: dict, packets: int) -> HarnessResult:
        n = len(self.ids)
        arrays = self.log.arrays()
        return HarnessResult(
            scenario=scenario,
            robot_ids=self.ids,
            times_s=arrays["times_s"],
            positions_m=arrays["positions_m"],
            headings_rad=arrays["headings_rad"],
            target_m=arrays["target_m"],
            obstacles_m=arrays["obstacles_m"],
            estimates_m=arrays["estimates_m"],
            estimate_cov=self.est_cov,
            target_estimates_m=arrays["target_estimates_m"],
            target_cov=np.asarray(self.tgt_cov).reshape(-1, n, 2, 2),
            modes=self.modes,
            goals_m=arrays["goals_m"],
            cells=self.cells,
            commands=arrays["commands"],
            min_clearance_m=arrays["min_clearance_m"],
            metrics=metrics,
            packets_sent=packets,
            reports=self.reports,
        )
