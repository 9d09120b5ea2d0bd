"""A harness run recorded as the world node records a ROS run, and written as a whole run folder."""

from __future__ import annotations

import contextlib
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
from encircle_agent.agent import Agent
from encircle_msgs_py.codecs import CELL_STAGE_STEPS, encode_cell_stages, encode_command, encode_report
from encircle_msgs_py.records import AgentReport, Command
from encircle_msgs_py.scenario import Scenario
from encircle_world.recording import (
    Recorder,
    stamp_ns_of,
    step_stamp_ns,
    summary_message,
    wants_cell_stages,
    world_watch,
)
from encircle_world.run_files import RunFolderWriteError, write_metrics, write_scenario, write_trajectories
from encircle_world.world import World

from encircle_msgs_py import topics

from .harness import HarnessObserver, HarnessResult, run_harness
from .run_folder import claim_run_dir


class HarnessRecording(HarnessObserver):
    """Record a harness run as the world node records a ROS run (pass as ``run_harness(observer=)``)."""

    def __init__(self, run_dir: Path, scenario: Scenario, cell_stage_steps: int = CELL_STAGE_STEPS) -> None:
        self.recorder = Recorder(run_dir)
        self.scenario = scenario
        self.cell_stage_steps = int(cell_stage_steps)
        self._radii = {r.id: r.radius_m for r in scenario.robots}
        self._dynamics = {r.id: r.dynamics for r in scenario.robots}
        self._extended = {o.id: np.asarray(o.polygon_m, dtype=float) for o in scenario.extended_obstacles}
        self.world: World | None = None
        self._agents: Mapping[int, Agent] = {}

    def start(self, world: World, agents: Mapping[int, Agent]) -> None:
        self.world, self._agents = world, agents

    def consensus_started(self, world: World, agents: Mapping[int, Agent]) -> None:
        stages = wants_cell_stages(world.step, self.cell_stage_steps)
        for agent in agents.values():
            agent.keep_cell_diagnostics = stages  # the raw and body-only cells cost two extra builds

    def step_done(self, world: World, reports: Mapping[int, AgentReport], commands: Mapping[int, Command]) -> None:
        write = self.recorder.write
        for i in sorted(reports):
            watch = encode_report(reports[i])
            stamp = stamp_ns_of(watch.estimate)
            write(topics.cmd_vel(i), encode_command(commands[i], self._dynamics[i]), stamp)
            write(topics.estimate(i), watch.estimate, stamp)
            write(topics.target_estimate(i), watch.target, stamp)
            write(topics.goal(i), watch.goal, stamp)
            write(topics.cell(i), watch.cell, stamp)
            write(topics.mode(i), watch.mode, stamp)
            diagnostics = self._agents[i].diagnostics if i in self._agents else None
            if self._agents[i].keep_cell_diagnostics and diagnostics is not None:
                cell = diagnostics.cell
                e = reports[i].estimate
                write(topics.cell_stages(i), encode_cell_stages(i, e.step, e.stamp_s, raw=cell.raw,
                                                                encumbrance=cell.after_encumbrance,
                                                                final=cell.polygon), stamp)
        modes = Counter(reports[i].mode if i in reports else "failed" for i in world.robot_ids)
        cells = {i: r.cell_m for i, r in reports.items()}
        goals = {i: r.goal_m for i, r in reports.items()}
        stamp = step_stamp_ns(world.step, world.dt_s)
        for topic, msg in world_watch(world, self._radii, self.scenario.formation.radius_m, cells, goals, modes,
                                      self._extended).items():
            write(topic, msg, stamp)
        self.recorder.flush()
        if self.recorder.error is not None:
            raise RunFolderWriteError(f"{self.recorder.path}: {self.recorder.error.strerror or self.recorder.error}"
                                      f" at step {world.step}; the recording keeps the steps before")

    def finish(self, summary: Mapping) -> None:
        """Record ``/world/summary`` at the last step's stamp and close the recording."""
        if self.world is not None and not self.recorder.closed:
            stamp = step_stamp_ns(self.world.step, self.world.dt_s)
            self.recorder.write(topics.WORLD_SUMMARY, summary_message(summary), stamp)
        self.recorder.close()


def run_recorded(scenario: Scenario, run_dir: Path, progress: Callable[[World, Mapping[int, str]], None] | None = None,
                 cell_stage_steps: int = CELL_STAGE_STEPS, force: bool = False) -> HarnessResult:
    """Run ``scenario`` in the harness and write its whole run folder, recording included.

    ``run_dir`` must be new or empty (``RunFolderError`` before anything is written), unless
    ``force``: then an earlier run's contents are deleted first (``run_folder.claim_run_dir``).

    Interrupted (``KeyboardInterrupt``), it still closes the recording and writes
    ``metrics.json`` with ``"interrupted": true``, then re-raises.
    """
    run_dir = claim_run_dir(Path(run_dir), force)
    write_scenario(run_dir, scenario)
    recording = HarnessRecording(run_dir, scenario, cell_stage_steps)
    try:
        result = run_harness(scenario, progress=progress, observer=recording)
    except BaseException as exc:
        summary = recording.world.metrics.summary() if recording.world is not None else {}
        summary["interrupted"] = True
        if recording.world is not None:
            summary["last_completed_step"] = recording.world.step
        recording.finish(summary)
        if isinstance(exc, KeyboardInterrupt):
            write_metrics(run_dir, summary)
        elif isinstance(exc, RunFolderWriteError):
            with contextlib.suppress(OSError):  # atomic: the whole file or none
                write_metrics(run_dir, summary)
        raise
    recording.finish(result.metrics)
    error = recording.recorder.error
    try:
        if error is not None:
            raise error
        write_metrics(run_dir, result.metrics)
        write_trajectories(run_dir, times_s=result.times_s, positions_m=result.positions_m,
                           headings_rad=result.headings_rad, target_m=result.target_m,
                           estimates_m=result.estimates_m, target_estimates_m=result.target_estimates_m,
                           goals_m=result.goals_m, commands=result.commands,
                           min_clearance_m=result.min_clearance_m)
    except OSError as err:
        raise RunFolderWriteError(f"{run_dir}: {err.strerror or err} (writing the run's final files)") from None
    return result
