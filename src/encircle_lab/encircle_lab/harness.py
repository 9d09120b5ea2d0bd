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
        rec.before_apply(reports, commands)
        if keep_reports:
            rec.reports.append(reports)
        world.apply(commands)
        rec.after_apply()
        observer.step_done(world, reports, commands)
        if progress is not None:
            progress(world, {i: r.mode for i, r in reports.items()})
    return rec.result(scenario, world.metrics.summary(), radio.packets_sent)


class _Recorder:
    def __init__(self, world: World) -> None:
        self.world = world
        self.ids = world.robot_ids
        self.reports: list[dict[int, AgentReport]] = []
        self.times = [world.t_s]
        t = world.truth()
        self.pos = [t.robot_positions_m.copy()]
        self.head = [t.robot_headings_rad.copy()]
        self.target = [t.target_m.copy()]
        self.obst = [t.obstacle_positions_m.copy()]
        self.est, self.est_cov, self.tgt, self.tgt_cov = [], [], [], []
        self.modes, self.goals, self.cells, self.cmds, self.clear = [], [], [], [], []

    def before_apply(self, reports: Mapping[int, AgentReport], commands: Mapping[int, Command]) -> None:
        n = len(self.ids)
        est = np.full((n, 2), np.nan)
        tgt = np.full((n, 2), np.nan)
        tgt_cov = np.full((n, 2, 2), np.nan)
        goals = np.full((n, 2), np.nan)
        cmds = np.zeros((n, 3))
        modes, cells, covs = [], [], []
        for k, i in enumerate(self.ids):
            r = reports.get(i)
            if r is None:
                modes.append("failed")
                cells.append(np.zeros((0, 2)))
                covs.append(np.full((2, 2), np.nan))
                continue
            est[k] = r.estimate.position_m
            covs.append(r.estimate.covariance)
            tgt[k] = r.target.position_m
            tgt_cov[k] = r.target.covariance_m2
            goals[k] = r.goal_m
            modes.append(r.mode)
            cells.append(r.cell_m)
            c = commands[i]
            cmds[k] = (c.linear_mps[0], c.linear_mps[1], c.angular_radps)
        self.est.append(est)
        self.est_cov.append(covs)
        self.tgt.append(tgt)
        self.tgt_cov.append(tgt_cov)
        self.goals.append(goals)
        self.modes.append(modes)
        self.cells.append(cells)
        self.cmds.append(cmds)

    def after_apply(self) -> None:
        t = self.world.truth()
        self.times.append(self.world.t_s)
        self.pos.append(t.robot_positions_m.copy())
        self.head.append(t.robot_headings_rad.copy())
        self.target.append(t.target_m.copy())
        self.obst.append(t.obstacle_positions_m.copy())
        clearance = self.world.last_clearance
        self.clear.append(clearance.min_clearance_m if clearance is not None else np.nan)

    def result(self, scenario: Scenario, metrics: dict, packets: int) -> HarnessResult:
        n = len(self.ids)
        return HarnessResult(
            scenario=scenario,
            robot_ids=self.ids,
            times_s=np.asarray(self.times),
            positions_m=np.asarray(self.pos),
            headings_rad=np.asarray(self.head),
            target_m=np.asarray(self.target),
            obstacles_m=np.asarray(self.obst).reshape(len(self.obst), -1, 2),
            estimates_m=np.asarray(self.est).reshape(-1, n, 2),
            estimate_cov=self.est_cov,
            target_estimates_m=np.asarray(self.tgt).reshape(-1, n, 2),
            target_cov=np.asarray(self.tgt_cov).reshape(-1, n, 2, 2),
            modes=self.modes,
            goals_m=np.asarray(self.goals).reshape(-1, n, 2),
            cells=self.cells,
            commands=np.asarray(self.cmds).reshape(-1, n, 3),
            min_clearance_m=np.asarray(self.clear),
            metrics=metrics,
            packets_sent=packets,
            reports=self.reports,
        )
