"""One trajectory log for the harness and the world node (``encircle_world.trajectory_log``, ``robot_outputs``)."""

from types import SimpleNamespace

import numpy as np
from encircle_lab.harness import run_harness
from encircle_msgs_py.records import Command
from encircle_world.robot_outputs import RobotOutputs, WatchQueue
from encircle_world.trajectory_log import TRAJECTORY_FIELDS, TrajectoryLog
from encircle_world.world import World

from tests.support.scenarios import tiny_scenario


def test_outputs_logged_in_any_order_land_at_their_step_and_missing_ones_are_nan():
    world = World(tiny_scenario())
    log = TrajectoryLog(world)
    for k in range(3):
        world.apply({1: Command(1, k, 0.0, np.array([0.2, 0.0]), 0.0)})
        log.step_done({1: Command(1, k, 0.0, np.array([0.2, 0.0]), 0.0)})
    log.output("estimates_m", 2, 3, [5.0, 6.0])  # late and out of order
    log.output("estimates_m", 0, 1, [1.0, 2.0])
    log.output("estimates_m", 7, 1, [9.0, 9.0])  # a step not applied yet: not in the arrays
    arrays = log.arrays()
    assert set(arrays) == set(TRAJECTORY_FIELDS)
    assert arrays["positions_m"].shape == (4, 3, 2) and arrays["commands"].shape == (3, 3, 3)
    assert arrays["estimates_m"].shape == (3, 3, 2)
    np.testing.assert_array_equal(arrays["estimates_m"][0, 0], [1.0, 2.0])
    np.testing.assert_array_equal(arrays["estimates_m"][2, 2], [5.0, 6.0])
    assert np.isnan(arrays["estimates_m"][1]).all() and np.isnan(arrays["goals_m"]).all()
    assert (arrays["commands"][:, 0, 0] == 0.2).all() and (arrays["commands"][:, 1:] == 0.0).all()


def test_the_harness_result_is_the_trajectory_log_of_its_run():
    result = run_harness(tiny_scenario(), max_steps=4)
    arrays = result.trajectories()
    assert set(arrays) == set(TRAJECTORY_FIELDS)
    assert arrays["times_s"].shape == (5,) and arrays["estimates_m"].shape == (4, 3, 2)
    assert np.isfinite(arrays["estimates_m"]).all() and np.isfinite(arrays["goals_m"]).all()


def test_a_mode_answers_the_step_of_its_turn_and_the_end_waits_for_every_output():
    world = World(tiny_scenario())
    outputs = RobotOutputs(world.robot_ids, TrajectoryLog(world), cell_stage_steps=10)
    stamped = SimpleNamespace(step=0, position_m=np.zeros(2), vertices_m=np.zeros((3, 2)))
    assert outputs.add("mode", 1, SimpleNamespace(mode="search")) == 0  # unstamped: the n-th answers step n − 1
    assert outputs.add("mode", 1, SimpleNamespace(mode="encircle")) == 1
    for name in ("estimate", "target_estimate", "goal", "cell"):
        assert not outputs.all_heard(1, 0)
        outputs.add(name, 1, stamped)
    assert not outputs.all_heard(1, 0)  # step 0 is a cell-stage step: its stages too
    outputs.add("cell_stages", 1, stamped)
    assert outputs.all_heard(1, 0) and not outputs.all_heard(2, 0)
    outputs.rejoined(2, 5)
    assert outputs.add("mode", 2, SimpleNamespace(mode="search")) == 5  # its next mode answers the step it rejoined at
    assert outputs.mode_counts({1}) == {"encircle": 1, "failed": 2}
    realtime = RobotOutputs(world.robot_ids, TrajectoryLog(world), cell_stage_steps=0, realtime=True)
    realtime.add("estimate", 1, SimpleNamespace(step=4, position_m=np.zeros(2)))
    assert realtime.add("mode", 1, SimpleNamespace(mode="search")) == 4  # real time: the last estimate's step


def test_the_watch_queue_holds_outputs_until_drained_then_notes_and_records_them_in_arrival_order():
    world = World(tiny_scenario())
    outputs = RobotOutputs(world.robot_ids, TrajectoryLog(world), cell_stage_steps=0)
    records = {b"m0": SimpleNamespace(mode="search"), b"g3": SimpleNamespace(step=3, position_m=np.ones(2)),
               b"bad": None, b"m1": SimpleNamespace(mode="encircle")}  # None: the decoder dropped it
    modes, recorded = [], []
    queue = WatchQueue(outputs, lambda name, i, raw: records[raw], lambda i, mode: modes.append((i, mode)),
                       lambda name, i, raw, step: recorded.append((name, i, raw, step)))
    for name, raw in (("mode", b"m0"), ("goal", b"g3"), ("goal", b"bad"), ("mode", b"m1")):
        queue.put(name, 1, raw)
    assert not modes and not recorded and not outputs.modes  # nothing decoded before the drain
    queue.drain()
    assert modes == [(1, "search"), (1, "encircle")] and outputs.modes[1] == "encircle"
    assert recorded == [("mode", 1, b"m0", 0), ("goal", 1, b"g3", 3), ("mode", 1, b"m1", 1)]
    assert not queue.pending
