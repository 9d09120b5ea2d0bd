"""The world's run folder during a run (``encircle_world.run_on_disk``): checkpoints that stream old steps out of memory."""

import json

import numpy as np
from encircle_msgs_py.records import Command
from encircle_msgs_py.scenario import load_scenario
from encircle_msgs_py.scenario.loader import with_robot_count
from encircle_world.checkpoint import CheckpointSchedule
from encircle_world.run_on_disk import PARTS_DIR, RunOnDisk
from encircle_world.trajectory_log import TRAJECTORY_FIELDS, TrajectoryLog
from encircle_world.world import World

EVERY = 5


def scenario():
    return with_robot_count(load_scenario("default", overrides={"end": {"kind": "duration", "duration_s": 30.0}}), 3)


def step(world: World, logs: list[TrajectoryLog]) -> None:
    k = world.step
    commands = {i: Command(i, k, 0.0, np.array([0.1 * i, 0.05 * k]), 0.0) for i in world.live_ids}
    for log in logs:
        for i in world.robot_ids:
            log.output("estimates_m", k, i, [k + 0.5, i])  # as a robot's published estimate of step k
    world.apply(commands)
    for log in logs:
        log.step_done(commands)


def test_checkpoints_stream_old_steps_out_and_every_trajectories_npz_stays_whole(tmp_path):
    world = World(scenario())
    streamed, whole = TrajectoryLog(world), TrajectoryLog(world)  # the same run, logged twice
    disk = RunOnDisk(tmp_path, world, streamed, CheckpointSchedule(EVERY, budget_fraction=1e9))  # each one due
    for _ in range(8 * EVERY):
        step(world, [streamed, whole])
        disk.after_step()
        if world.step % EVERY == 0:
            with np.load(tmp_path / "trajectories.npz") as on_disk:
                expected = whole.arrays()
                assert set(on_disk.files) == set(TRAJECTORY_FIELDS)
                for name in TRAJECTORY_FIELDS:
                    np.testing.assert_array_equal(on_disk[name], expected[name], err_msg=name)
            assert json.loads((tmp_path / "metrics.json").read_text())["last_completed_step"] == world.step
    # After a checkpoint memory holds one interval of steps; the older ones are in the parts.
    assert streamed.first_step == 7 * EVERY and streamed.steps == 8 * EVERY
    assert len(list((tmp_path / PARTS_DIR).glob("steps_*.npz"))) == 7
    streamed.output("estimates_m", 2, 1, [0.0, 0.0])  # an output of a step streamed out: dropped, counted
    assert streamed.late_outputs == 1
    assert disk.write_final()
    assert not (tmp_path / PARTS_DIR).exists()  # the final file is whole: the parts go
    with np.load(tmp_path / "trajectories.npz") as final:
        for name in TRAJECTORY_FIELDS:
            np.testing.assert_array_equal(final[name], whole.arrays()[name], err_msg=name)
    np.testing.assert_array_equal(disk.trajectories()["positions_m"], whole.arrays()["positions_m"])


def test_without_checkpoints_nothing_leaves_memory(tmp_path):
    world = World(scenario())
    log = TrajectoryLog(world)
    disk = RunOnDisk(tmp_path, world, log, CheckpointSchedule(0))
    for _ in range(3 * EVERY):
        step(world, [log])
        disk.after_step()
    assert log.first_step == 0 and not (tmp_path / "trajectories.npz").exists()
    assert disk.write_final()
    with np.load(tmp_path / "trajectories.npz") as final:
        assert final["commands"].shape == (3 * EVERY, 3, 3)
