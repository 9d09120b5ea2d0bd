"""A run's MCAP recording: every topic once per step, readable with rosbags, the same from both modes."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from encircle_lab.harness import run_harness  # noqa: E402
from encircle_lab.harness_recording import HarnessRecording, run_recorded  # noqa: E402
from encircle_lab.recording_reader import message_counts, read_recording  # noqa: E402
from encircle_msgs_py.scenario import load_scenario, resolved_yaml  # noqa: E402
from encircle_world.recording import RECORDING_DIR, recorded_topics  # noqa: E402
from shapely.geometry import box  # noqa: E402

from encircle_msgs_py import codecs, topics  # noqa: E402
from tests.support.processes import launcher_env  # noqa: E402
from tests.support.scenarios import tiny_scenario  # noqa: E402

# The default scenario's whole team, three rounds after its warm-up, one second.
ALL_ROBOTS = {"n_robots": None, "consensus": {"rounds": 3}}
RUN_TIMEOUT_S = 120.0


def expected_counts(robot_ids, steps: int) -> dict[str, int]:
    counts = {t: steps for t in (topics.WORLD_TRUTH, topics.WORLD_MARKERS, topics.WORLD_METRICS)}
    for i in robot_ids:
        counts.update({getattr(topics, name)(i): steps
                       for name in ("estimate", "target_estimate", "cell", "goal", "mode", "cmd_vel")})
        counts[topics.cell_stages(i)] = math.ceil(steps / codecs.CELL_STAGE_STEPS)
    counts[topics.WORLD_SUMMARY] = 1
    return counts


@pytest.fixture(scope="module")
def harness_run(tmp_path_factory):
    scenario = tiny_scenario(**ALL_ROBOTS)
    out = tmp_path_factory.mktemp("harness_run")
    recording = HarnessRecording(out, scenario)
    result = run_harness(scenario, observer=recording)
    recording.finish(result.metrics)
    return scenario, out, result, dict(recording.recorder.counts)


def test_a_harness_recording_holds_as_many_messages_per_topic_as_were_written(harness_run):
    scenario, out, result, written = harness_run
    steps = result.metrics["steps"]
    assert steps == 10
    assert message_counts(out) == written == expected_counts(scenario.robot_ids, steps)
    assert set(written) == set(recorded_topics(scenario.robot_ids))
    read_back = {}
    for topic, _, _ in read_recording(out):
        read_back[topic] = read_back.get(topic, 0) + 1
    assert read_back == written


def test_the_recording_is_an_mcap_rosbag2_of_standard_types(harness_run):
    _, out, _, _ = harness_run
    metadata = (out / RECORDING_DIR / "metadata.yaml").read_text()
    assert "storage_identifier: mcap" in metadata
    assert list((out / RECORDING_DIR).glob("*.mcap"))
    from rosbags.rosbag2 import Reader

    with Reader(out / RECORDING_DIR) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types[topics.WORLD_TRUTH] == "geometry_msgs/msg/PoseArray"
    assert types[topics.WORLD_MARKERS] == "visualization_msgs/msg/MarkerArray"
    assert types[topics.WORLD_METRICS] == "diagnostic_msgs/msg/DiagnosticArray"
    assert types[topics.WORLD_SUMMARY] == "std_msgs/msg/String"
    assert types[topics.estimate(1)] == "geometry_msgs/msg/PoseWithCovarianceStamped"
    assert types[topics.cmd_vel(1)] == "geometry_msgs/msg/TwistStamped"
    assert types[topics.cell(1)] == "geometry_msgs/msg/PolygonStamped"
    assert types[topics.cell_stages(1)] == "visualization_msgs/msg/MarkerArray"


def test_the_recording_reads_back_to_the_run_with_its_stamps(harness_run):
    scenario, out, result, _ = harness_run
    dt_ns = round(scenario.dt_s * 1e9)
    ids = scenario.robot_ids
    messages: dict[str, list] = {}
    for topic, stamp, msg in read_recording(out):
        messages.setdefault(topic, []).append((stamp, msg))
    truth = messages[topics.WORLD_TRUTH]
    assert [s for s, _ in truth] == [(k + 1) * dt_ns for k in range(10)]  # truth after step k: t_{k+1}
    for k, (_, msg) in enumerate(truth):
        xy = np.array([(p.position.x, p.position.y) for p in msg.poses])
        np.testing.assert_array_equal(xy[: len(ids)], result.positions_m[k + 1])
        np.testing.assert_array_equal(xy[len(ids)], result.target_m[k + 1])
    for n, i in enumerate(ids):
        estimates = messages[topics.estimate(i)]
        assert [s for s, _ in estimates] == [k * dt_ns for k in range(10)]  # outputs of step k: t_k
        xy = np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in estimates])
        np.testing.assert_array_equal(xy, result.estimates_m[:, n])
        assert [m.data.split(":")[0] for _, m in messages[topics.mode(i)]] == [modes[n] for modes in result.modes]
        assert [s for s, _ in messages[topics.cell_stages(i)]] == [0]
    summary = json.loads(messages[topics.WORLD_SUMMARY][0][1].data)
    assert summary["steps"] == 10 and summary == json.loads(json.dumps(summary))


def test_the_cell_stages_show_the_construction_raw_then_encumbrance_then_final(harness_run):
    _, out, _, _ = harness_run
    for _, _, msg in read_recording(out, {topics.cell_stages(1)}):
        assert [m.ns for m in msg.markers] == list(codecs.CELL_STAGES)
        rings = {m.ns: np.array([(p.x, p.y) for p in m.points]) for m in msg.markers}
        assert all(np.array_equal(r[0], r[-1]) for r in rings.values())  # closed LINE_STRIPs

        def area(xy):
            return 0.5 * abs(np.dot(xy[:, 0], np.roll(xy[:, 1], -1)) - np.dot(xy[:, 1], np.roll(xy[:, 0], -1)))

        assert area(rings["raw"]) >= area(rings["encumbrance"]) - 1e-6 >= area(rings["final"]) - 2e-6


def test_the_cell_stages_codec_round_trips_and_rejects_junk():
    msg = codecs.encode_cell_stages(4, 30, 3.0, raw=box(0, 0, 2, 2), encumbrance=np.array([[0, 0], [1, 0], [0, 1]]),
                                    final=None)
    decoded = codecs.decode_cell_stages(msg, 4, 0.1)
    assert (decoded.robot_id, decoded.step, decoded.stamp_s) == (4, 30, 3.0)
    assert set(decoded.stages) == {"raw", "encumbrance"}
    np.testing.assert_array_equal(decoded.stages["encumbrance"], [[0, 0], [1, 0], [0, 1]])
    msg.markers[0].ns = "bogus"
    assert isinstance(codecs.decode_cell_stages(msg, 4, 0.1), codecs.Rejection)
    assert isinstance(codecs.decode_cell_stages("not a message", 4, 0.1), codecs.Rejection)
    with pytest.raises(ValueError):
        codecs.encode_cell_stages(4, 30, 3.0, sketch=box(0, 0, 1, 1))


def test_run_recorded_writes_the_whole_run_folder(tmp_path):
    run_recorded(tiny_scenario(**ALL_ROBOTS), tmp_path / "run")
    names = {p.name for p in (tmp_path / "run").iterdir()}
    assert names == {"scenario.yaml", "metrics.json", "metrics.md", "trajectories.npz", RECORDING_DIR}
    assert message_counts(tmp_path / "run")[topics.WORLD_SUMMARY] == 1
    assert load_scenario(tmp_path / "run" / "scenario.yaml") == tiny_scenario(**ALL_ROBOTS)


@pytest.mark.slow
def test_ctrl_c_in_harness_mode_leaves_a_complete_recording(tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "encircle_lab.cli", "run", "--mode", "harness", "--duration", "120",
               "--out", str(out), "--quiet"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not list((out / RECORDING_DIR).glob("*.mcap")):  # the Ctrl-C handler is up by then
            assert process.poll() is None, process.communicate()[1][-2000:]
            assert time.monotonic() < deadline
            time.sleep(0.1)
        time.sleep(1.5)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True
    counts = message_counts(out)
    steps = metrics["steps"]
    assert 1 <= steps < 1200
    assert counts == expected_counts(load_scenario("default").robot_ids, steps)


@pytest.mark.ros
@pytest.mark.slow
def test_a_ros_run_records_the_same_topics_and_estimates_as_the_harness(tmp_path):
    scenario = tiny_scenario()
    path = tmp_path / "tiny.yaml"
    path.write_text(resolved_yaml(scenario))
    out = tmp_path / "ros"
    env = launcher_env()
    command = [sys.executable, "-m", "encircle_lab.cli", "run", "--mode", "ros", "--scenario", str(path),
               "--out", str(out), "--quiet"]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    harness_dir = tmp_path / "harness"
    result = run_recorded(scenario, harness_dir)
    assert message_counts(out) == message_counts(harness_dir) == expected_counts(scenario.robot_ids, 10)
    for n, i in enumerate(scenario.robot_ids):
        ros = [m.pose.pose.position for _, _, m in read_recording(out, {topics.estimate(i)})]
        np.testing.assert_allclose([(p.x, p.y) for p in ros], result.estimates_m[:, n], rtol=0, atol=1e-9)


def test_latched_topics_are_recorded_latched_and_every_marker_array_carries_the_walls(tmp_path):
    """``ros2 bag play`` offers what metadata.yaml says: the markers and summary stay latched,
    and a late RViz gets the walls from whichever marker array it receives first."""
    from rosbags.interfaces import QosDurability
    from rosbags.rosbag2 import Reader

    scenario = load_scenario("crowded", overrides={"end": {"kind": "duration", "duration_s": 0.4}})
    run_recorded(scenario, tmp_path / "run")
    with Reader(tmp_path / "run" / RECORDING_DIR) as reader:
        offered = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    for topic, profiles in offered.items():
        assert len(profiles) == 1, topic
        latched = topic in (topics.WORLD_MARKERS, topics.WORLD_SUMMARY)
        assert (profiles[0].durability == QosDurability.TRANSIENT_LOCAL) == latched, topic
    walls = [sum(m.ns == "extended" for m in msg.markers)
             for topic, _, msg in read_recording(tmp_path / "run") if topic == topics.WORLD_MARKERS]
    assert len(walls) == 4 and all(n == len(scenario.extended_obstacles) > 0 for n in walls), walls
