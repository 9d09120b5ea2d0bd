"""The wire layer: topic names, QoS profiles and the codecs between records and ROS messages."""

from __future__ import annotations

import array
import copy
import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("geometry_msgs.msg")
rclpy_serialization = pytest.importorskip("rclpy.serialization")

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import KeyValue  # noqa: E402
from encircle_msgs_py.codecs import CellPolygon, GoalPoint, ModeStatus, Rejection  # noqa: E402
from encircle_msgs_py.records import (  # noqa: E402
    TARGET_ID,
    AgentReport,
    BoundaryStretch,
    Command,
    ConsensusPacket,
    Detection,
    Detections,
    Estimate,
    FloodPacket,
    GpsFix,
    LinkTable,
    Reception,
    TargetEstimate,
)
from geometry_msgs.msg import Point32  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String  # noqa: E402

from encircle_msgs_py import codecs, qos, topics  # noqa: E402

DT = 0.1
STEP = 7
T = codecs.sim_time_s(STEP, DT)  # 0.7000000000000001: not a short decimal
ROSTER = (1, 2, 3, 5)


# ---------------------------------------------------------------------------------------------
# Helpers


def wire(msg):
    """Return the message as a subscriber receives it (serialised and deserialised)."""
    return rclpy_serialization.deserialize_message(rclpy_serialization.serialize_message(msg), type(msg))


def assert_same(a, b, heading_ulps: int = 0) -> None:
    """Assert two records are equal field by field: arrays bit-exact, floats exact."""
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
            assert x.shape == y.shape, f.name
            assert np.array_equal(x, y), f"{f.name}: {x} != {y}"
        elif isinstance(x, tuple) and x and dataclasses.is_dataclass(x[0]):
            assert len(x) == len(y), f.name
            for u, v in zip(x, y, strict=True):
                assert_same(u, v)
        elif f.name == "heading_rad" and x is not None and y is not None:
            assert abs(x - y) <= heading_ulps * math.ulp(max(abs(x), abs(y))), f"heading {x} != {y}"
        else:
            assert x == y, f"{f.name}: {x!r} != {y!r}"
            assert type(x) is type(y) or {type(x), type(y)} <= {int, float}, f.name


def spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    a = rng.normal(size=(n, n)) * scale
    return a @ a.T + np.eye(n) * 1e-3


RNG = np.random.default_rng(20240607)


def gps() -> GpsFix:
    return GpsFix(3, STEP, T, np.array([12.345678901234567, -0.1]), spd(RNG, 2, 3.0))


def detections() -> Detections:
    items = (
        Detection("robot", 2, np.array([1.0 / 3.0, -2.5]), spd(RNG, 2, 0.3), "body"),
        Detection("target", TARGET_ID, np.array([-7.25, 0.1 + 0.2]), spd(RNG, 2, 0.3), "body"),
        Detection("obstacle", None, np.array([3.0, 4.0]), spd(RNG, 2, 0.3), "body"),
    )
    stretches = (BoundaryStretch(np.array([[0.5, 0.5], [2.0, 0.5], [2.0, 3.0 / 7.0]]), spd(RNG, 2, 0.3), "body"),)
    return Detections(3, STEP, T, items, stretches, "body")


def link_table() -> LinkTable:
    return LinkTable(STEP, T, (1, 2, 3, 5), frozenset({(1, 2), (2, 1), (3, 5), (5, 3), (2, 3)}))


def packet(indicator: bool = True, done: bool = False) -> ConsensusPacket:
    k = 5
    blocks = np.stack([spd(RNG, 2) for _ in range(k)])
    return ConsensusPacket(
        sender_id=2, step=STEP, round=31, entity_ids=(1, 2, 3, 5, TARGET_ID), information=blocks,
        information_vector=RNG.normal(size=(k, 2)) * 1e3, degree=2,
        component_indicator=RNG.uniform(size=4) if indicator else None, done=done,
        heard_steps=np.array([STEP, STEP - 3, -1.0, STEP]) if indicator else None,
    )


def flood_packet(done: bool = False) -> FloodPacket:
    origins = (1, 1, 2, 5, 5, 5)
    entities = (1, TARGET_ID, 2, 1, 5, TARGET_ID)
    blocks = np.stack([spd(RNG, 2) for _ in origins])
    return FloodPacket(sender_id=2, step=STEP, round=3, origin_ids=origins, entity_ids=entities,
                       information=blocks, information_vector=RNG.normal(size=(len(origins), 2)) * 1e3,
                       known_origins=(1, 2, 3, 5), done=done)


def unicycle_command() -> Command:
    return Command(3, STEP, T, np.array([1.2345, 0.0]), -0.3)


def linear_command() -> Command:
    return Command(3, STEP, T, np.array([1.2345, -4.0 / 3.0]), 0.0)


def unicycle_estimate(heading: float = 2.0) -> Estimate:
    return Estimate(3, STEP, T, np.array([4.0, 1.0 / 9.0]), heading, spd(RNG, 3))


def linear_estimate() -> Estimate:
    return Estimate(3, STEP, T, np.array([4.0, 1.0 / 9.0]), None, spd(RNG, 2))


def target_estimate() -> TargetEstimate:
    return TargetEstimate(3, STEP, T, np.array([-20.0, 13.0 / 7.0]), spd(RNG, 2, 10.0))


def goal() -> GoalPoint:
    return GoalPoint(3, STEP, T, np.array([0.1, -0.2]))


def cell() -> CellPolygon:
    return CellPolygon(3, STEP, T, np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]]))


# (name, record factory, encode, decode) — the decoders all take the robot 3 / dt 0.1 context.
CODECS = [
    ("gps", gps, codecs.encode_gps_fix, lambda m: codecs.decode_gps_fix(m, 3, DT)),
    ("detections", detections, codecs.encode_detections, lambda m: codecs.decode_detections(m, 3, DT, ROSTER)),
    ("links", link_table, codecs.encode_link_table, lambda m: codecs.decode_link_table(m, DT, ROSTER)),
    ("consensus", packet, codecs.encode_consensus_packet, lambda m: codecs.decode_consensus_packet(m, ROSTER)),
    ("flood", flood_packet, codecs.encode_flood_packet, lambda m: codecs.decode_flood_packet(m, ROSTER)),
    ("cmd_unicycle", unicycle_command, lambda r: codecs.encode_command(r, "unicycle"),
     lambda m: codecs.decode_command(m, 3, DT, "unicycle")),
    ("cmd_linear", linear_command, lambda r: codecs.encode_command(r, "linear"),
     lambda m: codecs.decode_command(m, 3, DT, "linear")),
    ("estimate_unicycle", unicycle_estimate, codecs.encode_estimate, lambda m: codecs.decode_estimate(m, 3, DT)),
    ("estimate_linear", linear_estimate, codecs.encode_estimate, lambda m: codecs.decode_estimate(m, 3, DT)),
    ("target", target_estimate, codecs.encode_target_estimate, lambda m: codecs.decode_target_estimate(m, 3, DT)),
    ("goal", goal, codecs.encode_goal, lambda m: codecs.decode_goal(m, 3, DT)),
    ("cell", cell, codecs.encode_cell, lambda m: codecs.decode_cell(m, 3, DT)),
    ("mode", lambda: ModeStatus("stopped", "non-finite estimate"), codecs.encode_mode, codecs.decode_mode),
]
CODEC_IDS = [c[0] for c in CODECS]
UNSTAMPED = ("consensus", "flood", "mode")


def rejected(result, *words: str) -> None:
    assert isinstance(result, Rejection), f"expected a Rejection, got {result!r}"
    assert isinstance(result.reason, str) and result.reason
    for w in words:
        assert w in result.reason, f"{w!r} not in {result.reason!r}"


# ---------------------------------------------------------------------------------------------
# Topics and QoS


def test_topic_names_follow_the_per_robot_namespaces():
    assert topics.gps(4) == "/robot_4/gps"
    assert topics.detections(4) == "/robot_4/detections"
    assert topics.cmd_vel(12) == "/robot_12/cmd_vel"
    assert [topics.estimate(1), topics.target_estimate(1), topics.goal(1), topics.cell(1), topics.mode(1)] == [
        "/robot_1/estimate", "/robot_1/target_estimate", "/robot_1/goal", "/robot_1/cell", "/robot_1/mode"]
    assert (topics.CLOCK, topics.RADIO_LINKS, topics.RADIO_CONSENSUS) == ("/clock", "/radio/links", "/radio/consensus")
    assert (topics.WORLD_STEP, topics.ROBOT_READY) == ("/world/step", "/robots/ready")
    assert topics.MAP_FRAME == "map" and topics.base_link(4) == "robot_4/base_link"
    assert topics.reception(3) == "/robot_3/radio_reception"
    assert set(topics.robot_topics(2).values()) == {topics.gps(2), topics.detections(2), topics.reception(2),
                                                     topics.cmd_vel(2),
                                                     topics.estimate(2), topics.target_estimate(2),
                                                     topics.goal(2), topics.cell(2), topics.mode(2)}


def test_robot_id_is_recovered_from_its_topics_and_frame_only():
    assert all(topics.robot_id_from_topic(t) == 17 for t in topics.robot_topics(17).values())
    assert topics.robot_id_from_topic("/robot_17") == 17
    for other in ("/radio/links", "/robot_/gps", "/robot_0/gps", "/robot_1x/gps", "robot_1/gps", "/robot_01/gps", 5):
        assert topics.robot_id_from_topic(other) is None
    assert topics.robot_id_from_frame("robot_9/base_link") == 9
    assert topics.robot_id_from_frame("map") is None


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "3"])
def test_topic_functions_refuse_a_bad_robot_id(bad):
    with pytest.raises(ValueError):
        topics.gps(bad)


def test_qos_profiles_are_reliable_and_sized_on_purpose():
    for profile in (qos.SENSOR, qos.COMMAND, qos.WATCH, qos.STEP, qos.LATCHED, qos.CONSENSUS(8), qos.READY(8)):
        assert profile.reliability == ReliabilityPolicy.RELIABLE
    assert qos.SENSOR.depth == 2 and qos.COMMAND.depth == 10 and qos.WATCH.depth == 10
    assert qos.LATCHED.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.LATCHED.depth == 1
    assert qos.CONSENSUS(8).depth == 4 * 8 + 16 and qos.CONSENSUS(8).durability == DurabilityPolicy.VOLATILE
    assert qos.READY(8).depth >= 8 and qos.READY(8).durability == DurabilityPolicy.TRANSIENT_LOCAL
    # The robots' reader of the shutdown order: latched like its writer, deeper than a burst of garbage.
    assert qos.LATCHED_ORDER.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.LATCHED_ORDER.depth >= 8
    assert qos.LATCHED_ORDER.reliability == ReliabilityPolicy.RELIABLE


# ---------------------------------------------------------------------------------------------
# Stamps


@settings(derandomize=True, max_examples=300, deadline=None)
@given(step=st.integers(0, 10_000_000), dt=st.sampled_from([0.001, 0.01, 0.02, 0.05, 0.1, 0.2, 0.25, 1.0 / 3.0]))
def test_step_stamps_round_trip_exactly(step, dt):
    t = codecs.sim_time_s(step, dt)
    stamp = codecs.stamp_from_seconds(t)
    assert stamp.nanosec < 1_000_000_000 and codecs.nanoseconds_from_stamp(stamp) == round(t * 1e9)
    assert codecs.step_from_stamp(wire(stamp), dt) == step


def test_seconds_from_stamp_inverts_stamp_from_seconds_to_the_nanosecond():
    for t in (0.0, 0.3, 1.5, 12345.678901234, 2.0**31 - 1.0):
        assert codecs.seconds_from_stamp(codecs.stamp_from_seconds(t)) == t
    assert codecs.stamp_from_seconds(1.9999999999) == Time(sec=2, nanosec=0)


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, 2.0**31])
def test_stamp_from_seconds_refuses_times_outside_ros_time(bad):
    with pytest.raises(ValueError):
        codecs.stamp_from_seconds(bad)


@pytest.mark.parametrize(("stamp", "dt", "words"), [
    (Time(sec=-1, nanosec=0), DT, ("negative",)),
    (Time(sec=0, nanosec=50_000_123), DT, ("grid",)),
    (Time(sec=0, nanosec=1_000_000_000), DT, ("nanosec",)),
    (Time(sec=1, nanosec=0), 0.0, ("dt_s",)),
    (Time(sec=1, nanosec=0), math.nan, ("dt_s",)),
    ("0.7", DT, ("builtin_interfaces/Time",)),
])
def test_bad_stamps_are_rejected(stamp, dt, words):
    rejected(codecs.step_from_stamp(stamp, dt), *words)


# ---------------------------------------------------------------------------------------------
# Round trips


@pytest.mark.parametrize(("name", "make", "encode", "decode"), CODECS, ids=CODEC_IDS)
def test_every_record_round_trips_exactly_over_the_wire(name, make, encode, decode):
    record = make()
    decoded = decode(wire(encode(record)))
    if name == "cell":  # Point32 is float32: the cell comes back rounded to float32
        record = dataclasses.replace(record, vertices_m=record.vertices_m.astype(np.float32).astype(float))
    assert_same(record, decoded, heading_ulps=1)


def test_detections_keep_kinds_ids_frames_and_order():
    d = Detections(4, 0, 0.0, (
        Detection("obstacle", None, np.array([1.0, 2.0]), np.eye(2) * 0.09, "map"),
        Detection("robot", 1, np.array([-1.0, 2.0]), np.eye(2) * 0.09, "map"),
    ), (BoundaryStretch(np.array([[1e-300, 5e5], [1.0, 2.0]]), np.eye(2), "map"),))
    assert_same(d, codecs.decode_detections(wire(codecs.encode_detections(d)), 4, DT))
    empty = Detections(4, 3, codecs.sim_time_s(3, DT))
    assert_same(empty, codecs.decode_detections(wire(codecs.encode_detections(empty)), 4, DT))
    body = Detections(4, 3, codecs.sim_time_s(3, DT), frame="body")
    assert_same(body, codecs.decode_detections(wire(codecs.encode_detections(body)), 4, DT))


def test_no_obstacle_identity_crosses_the_codec():
    d = Detections(4, 0, 0.0, (
        Detection("obstacle", 9, np.array([1.0, 2.0]), np.eye(2) * 0.09, "map"),
        Detection("obstacle", 3, np.array([5.0, 2.0]), np.eye(2) * 0.09, "map"),
    ), (BoundaryStretch(np.array([[1.0, 1.0], [1.0, 2.0]]), np.eye(2), "map"),))
    msg = codecs.encode_detections(d)
    assert [s.name for s in msg.status] == ["obstacle/1", "obstacle/2", "stretch/1"]  # places, not ids
    assert all("9" not in s.name and "3" not in s.name for s in msg.status)
    back = codecs.decode_detections(wire(msg), 4, DT)
    assert [x.entity_id for x in back.items] == [None, None]
    assert not any(hasattr(s, "entity_id") for s in back.stretches)


def test_detections_are_readable_key_values_in_the_robot_frame():
    msg = codecs.encode_detections(detections())
    assert msg.header.frame_id == "robot_3/base_link"  # REP 105: the header's frame is the entries'
    names = [s.name for s in msg.status]
    assert names == ["robot/2", "target/0", "obstacle/1", "stretch/1"]
    assert [kv.key for kv in msg.status[0].values] == ["x", "y", "cov_xx", "cov_xy", "cov_yy"]
    assert msg.status[0].values[0].value == repr(1.0 / 3.0)
    assert {s.hardware_id for s in msg.status} == {"robot_3/base_link"}
    assert [kv.key for kv in msg.status[3].values][:6] == ["px0", "py0", "px1", "py1", "px2", "py2"]
    linear = codecs.encode_detections(Detections(3, STEP, T, (Detection("target", 0, np.zeros(2), np.eye(2), "map"),)))
    assert linear.header.frame_id == "map" and linear.status[0].hardware_id == "map"


def test_a_record_whose_entries_disagree_with_its_frame_cannot_be_encoded():
    with pytest.raises(ValueError, match="frame"):
        codecs.encode_detections(Detections(3, STEP, T, (Detection("target", 0, np.zeros(2), np.eye(2), "body"),)))


def test_link_table_reads_as_live_and_directed_links():
    msg = codecs.encode_link_table(link_table())
    values = {kv.key: kv.value for kv in msg.status[0].values}
    assert values == {"live": "1,2,3,5", "links": "1>2,2>1,2>3,3>5,5>3"}
    empty = LinkTable(0, 0.0, (2,), frozenset())
    assert_same(empty, codecs.decode_link_table(wire(codecs.encode_link_table(empty)), DT, ROSTER))


@pytest.mark.parametrize(("indicator", "done"), [(True, False), (False, True)])
def test_consensus_packet_round_trips_with_and_without_indicator(indicator, done):
    p = packet(indicator, done)
    assert_same(p, codecs.decode_consensus_packet(wire(codecs.encode_consensus_packet(p)), ROSTER))


def test_consensus_layout_carries_the_header_as_labelled_dimensions():
    p = packet()
    msg = codecs.encode_consensus_packet(p)
    dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
    assert dims == [("sender", 2, 0), ("step", STEP, 0), ("round", 31, 0), ("degree", 2, 0), ("done", 0, 0),
                    ("entities", 5, 7), ("indicator", 4, 1), ("heard", 4, 1)]
    data = np.asarray(msg.data)
    assert len(data) == 5 * 7 + 4 + 4
    np.testing.assert_array_equal(data[-4:], p.heard_steps)
    row = data[7:14]
    assert row[0] == 2 and np.array_equal(row[1:5], p.information[1].ravel())
    assert np.array_equal(row[5:7], p.information_vector[1])


@pytest.mark.parametrize("heard", [[1.5, 0.0, 0.0, 0.0], [-2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
def test_consensus_packet_with_bad_heard_steps_is_rejected(heard):
    p = dataclasses.replace(packet(), heard_steps=np.array(heard))
    rejected(codecs.decode_consensus_packet(codecs.encode_consensus_packet(p), ROSTER), "ConsensusPacket")


def test_reception_round_trips_and_tells_only_its_robots_senders():
    r = Reception(3, STEP, T, (1, 5))
    msg = codecs.encode_reception(r)
    assert_same(r, codecs.decode_reception(wire(msg), 3, DT, ROSTER))
    assert msg.status[0].hardware_id == "robot_3/base_link"
    failed = Reception(2, STEP, T, (), live=False)
    assert_same(failed, codecs.decode_reception(wire(codecs.encode_reception(failed)), 2, DT, ROSTER))
    assert Reception.of(link_table(), 3) == Reception(3, STEP, T, (2, 5))
    assert Reception.of(link_table(), 4) == Reception(4, STEP, T, (), live=False)


def test_the_step_inputs_give_every_robot_its_reception_and_only_the_live_ones_readings():
    # Robot 3 is live (it has a fix); robot 4 (failed, no fix) gets its reception alone.
    fix, dets = gps(), detections()  # each call draws new covariances
    sent = codecs.encode_step_inputs(STEP, DT, (3, 4), {3: fix}, {3: dets}, link_table())
    assert set(sent.gps) == set(sent.detections) == {3} and set(sent.receptions) == {3, 4}
    assert_same(fix, codecs.decode_gps_fix(wire(sent.gps[3]), 3, DT))
    assert_same(dets, codecs.decode_detections(wire(sent.detections[3]), 3, DT, ROSTER))
    assert_same(Reception.of(link_table(), 3), codecs.decode_reception(wire(sent.receptions[3]), 3, DT, ROSTER))
    assert_same(Reception.of(link_table(), 4), codecs.decode_reception(wire(sent.receptions[4]), 4, DT, ROSTER))
    assert_same(link_table(), codecs.decode_link_table(wire(sent.links), DT))
    assert codecs.decode_step(wire(sent.step), DT) == STEP and sent.clock.clock == codecs.stamp_from_seconds(T)


def test_a_watch_output_decodes_from_its_serialised_bytes_by_topic_name():
    own, target = unicycle_estimate(), target_estimate()  # each call draws new covariances
    report = AgentReport(own, target, cell().vertices_m, goal().position_m, "reach")
    msgs = codecs.encode_report(report)
    for name, msg, record in (("estimate", msgs.estimate, own), ("goal", msgs.goal, goal()),
                              ("target_estimate", msgs.target, target), ("cell", msgs.cell, cell())):
        assert_same(record, codecs.decode_watch_output(name, rclpy_serialization.serialize_message(msg), 3, DT,
                                                       "unicycle"))
    raw_mode = rclpy_serialization.serialize_message(msgs.mode)
    assert codecs.decode_watch_output("mode", raw_mode, 3, DT, "unicycle") == ModeStatus("reach")
    # The robot's dynamics decide the estimate's shape: a unicycle's is no linear robot's.
    raw = rclpy_serialization.serialize_message(msgs.estimate)
    assert isinstance(codecs.decode_watch_output("estimate", raw, 3, DT, "linear"), Rejection)


@pytest.mark.parametrize(("robot_id", "senders", "live", "why"), [
    (2, "1,5", "1", "frame_id"),  # another robot's reception
    (3, "5,1", "1", "ascending"),
    (3, "1,3", "1", "own senders"),
    (3, "1,9", "1", "roster"),
    (3, "1", "yes", "live"),
    (3, "1", "0", "hears nobody"),
    (3, "1;2", "1", "senders"),
])
def test_bad_receptions_are_rejected(robot_id, senders, live, why):
    msg = codecs.encode_reception(Reception(3, STEP, T, (1,)))
    msg.status[0].values = [KeyValue(key="senders", value=senders), KeyValue(key="live", value=live)]
    got = codecs.decode_reception(msg, robot_id, DT, ROSTER)
    assert isinstance(got, Rejection) and why in got.reason, got


def test_empty_consensus_packet_round_trips():
    p = ConsensusPacket(1, 0, 0, (), np.zeros((0, 2, 2)), np.zeros((0, 2)))
    assert_same(p, codecs.decode_consensus_packet(wire(codecs.encode_consensus_packet(p))))


def test_commands_use_the_body_frame_for_unicycles_and_map_for_linear_robots():
    assert codecs.encode_command(unicycle_command(), "unicycle").header.frame_id == "robot_3/base_link"
    assert codecs.encode_command(linear_command(), "linear").header.frame_id == "map"
    msg = codecs.encode_command(unicycle_command(), "unicycle")
    assert (msg.twist.linear.x, msg.twist.angular.z) == (1.2345, -0.3)
    assert codecs.nanoseconds_from_stamp(msg.header.stamp) == 700_000_000


@settings(derandomize=True, max_examples=300, deadline=None)
@given(heading=st.floats(-math.pi, math.pi))
def test_heading_round_trips_to_within_one_ulp(heading):
    e = unicycle_estimate(heading)
    d = codecs.decode_estimate(wire(codecs.encode_estimate(e)), 3, DT, "unicycle")
    assert_same(e, d, heading_ulps=1)


def test_estimate_covariance_uses_x_y_yaw_and_marks_a_missing_heading():
    u = codecs.encode_estimate(unicycle_estimate())
    full = np.asarray(u.pose.covariance).reshape(6, 6)
    assert np.count_nonzero(full[2:5, :]) == 0 and np.count_nonzero(full[:, 2:5]) == 0
    lin = codecs.encode_estimate(linear_estimate())
    assert lin.pose.covariance[35] == codecs.UNKNOWN_VARIANCE == 1.0e9  # "unknown", not sensor_msgs' −1
    assert (lin.pose.pose.orientation.z, lin.pose.pose.orientation.w) == (0.0, 1.0)
    gps_msg = codecs.encode_gps_fix(gps())
    assert [i for i, v in enumerate(gps_msg.pose.covariance) if v != 0.0] == [0, 1, 6, 7]


def test_a_linear_estimate_decodes_with_the_unknown_mark_and_with_older_recordings_minus_one():
    lin = codecs.encode_estimate(linear_estimate())
    assert codecs.decode_estimate(wire(lin), 3, DT, "linear").heading_rad is None
    legacy = wire(lin)
    cov = list(legacy.pose.covariance)
    cov[35] = -1.0
    legacy.pose.covariance = cov
    assert codecs.decode_estimate(legacy, 3, DT, "linear").heading_rad is None
    cov[35] = -2.0  # any other negative variance is still refused
    legacy.pose.covariance = cov
    assert isinstance(codecs.decode_estimate(legacy, 3, DT, "linear"), Rejection)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(x=st.floats(-9.9e5, 9.9e5), y=st.floats(-9.9e5, 9.9e5), seed=st.integers(0, 2**32 - 1))
def test_any_plausible_gps_fix_round_trips_exactly(x, y, seed):
    fix = GpsFix(1, 3, codecs.sim_time_s(3, DT), np.array([x, y]), spd(np.random.default_rng(seed), 2, 2.0))
    assert_same(fix, codecs.decode_gps_fix(wire(codecs.encode_gps_fix(fix)), 1, DT))


def test_mode_text_is_the_mode_then_the_reason():
    assert codecs.encode_mode(ModeStatus("keep")).data == "keep"
    assert codecs.encode_mode(ModeStatus("stopped", "non-finite estimate")).data == "stopped: non-finite estimate"
    for status in (ModeStatus("keep"), ModeStatus("failed", " odd: reason "), ModeStatus("search", "")):
        assert codecs.decode_mode(codecs.encode_mode(status)) == status


def test_step_ready_and_clock_announcements_round_trip():
    assert codecs.decode_step(wire(codecs.encode_step(12345, DT)), DT) == 12345
    assert codecs.encode_step(3, DT).frame_id == "map"
    assert codecs.decode_ready(wire(codecs.encode_ready(5, 1.0)), ROSTER) == 5
    assert codecs.encode_clock(T).clock == codecs.stamp_from_seconds(T)


def test_agent_report_encodes_to_its_five_watch_messages():
    report = AgentReport(unicycle_estimate(), target_estimate(), cell().vertices_m, goal().position_m, "reach")
    msgs = codecs.encode_report(report)
    assert_same(report.target, codecs.decode_target_estimate(msgs.target, 3, DT))
    assert_same(goal(), codecs.decode_goal(msgs.goal, 3, DT))
    assert_same(cell(), codecs.decode_cell(msgs.cell, 3, DT))
    assert codecs.decode_mode(msgs.mode) == ModeStatus("reach")


# ---------------------------------------------------------------------------------------------
# Rejections


@pytest.mark.parametrize(("name", "make", "encode", "decode"), CODECS, ids=CODEC_IDS)
@pytest.mark.parametrize("wrong", [None, 42, "text", String(data="keep"), Point32()])
def test_a_wrong_message_type_is_rejected(name, make, encode, decode, wrong):
    if name == "mode" and isinstance(wrong, String):
        return
    rejected(decode(wrong), "expected")


@pytest.mark.parametrize(("name", "make", "encode", "decode"), [c for c in CODECS if c[0] not in UNSTAMPED],
                         ids=[i for i in CODEC_IDS if i not in UNSTAMPED])
@pytest.mark.parametrize(("stamp", "words"), [
    (Time(sec=-3, nanosec=0), "negative"), (Time(sec=0, nanosec=123_456), "grid"), (Time(sec=0, nanosec=2**32 - 1), "nanosec"),
])
def test_bad_stamps_of_stamped_messages_are_rejected(name, make, encode, decode, stamp, words):
    msg = encode(make())
    msg.header.stamp = stamp
    rejected(decode(msg), words)


@pytest.mark.parametrize(("name", "make", "encode", "decode"), [c for c in CODECS if c[0] not in UNSTAMPED],
                         ids=[i for i in CODEC_IDS if i not in UNSTAMPED])
def test_a_wrong_frame_is_rejected(name, make, encode, decode):
    msg = encode(make())
    msg.header.frame_id = "odom"
    rejected(decode(msg), "frame_id")


@pytest.mark.parametrize(("path", "value", "words"), [
    ("pose.pose.position.x", math.nan, "not finite"),
    ("pose.pose.position.y", math.inf, "not finite"),
    ("pose.pose.position.x", 2e6, "implausibly large"),
    ("pose.pose.position.z", 1.0, "planar"),
    ("pose.pose.position.x", "1.0", "must be a number"),
    ("pose.pose.orientation.w", 0.5, "identity"),
])
def test_pose_fields_are_validated(path, value, words):
    msg = codecs.encode_gps_fix(gps())
    *parents, leaf = path.split(".")
    target = msg
    for p in parents:
        target = getattr(target, p)
    setattr(target, leaf, value)
    rejected(codecs.decode_gps_fix(msg, 3, DT), *words)


@pytest.mark.parametrize(("index", "value", "words"), [
    (1, 5.0, "not symmetric"),
    (0, -1.0, "positive semi-definite"),
    (14, 1.0, "outside"),
    (35, 1.0, "outside"),
    (7, math.nan, "non-finite"),
    (0, 1e13, "implausibly large"),
])
def test_gps_covariance_is_validated(index, value, words):
    msg = codecs.encode_gps_fix(gps())
    msg.pose.covariance[index] = value
    rejected(codecs.decode_gps_fix(msg, 3, DT), *words)


def test_a_covariance_of_the_wrong_length_is_rejected():
    msg = codecs.encode_gps_fix(gps())
    msg.pose._covariance = np.zeros(35)  # bypass the setter, as a broken sender could
    rejected(codecs.decode_gps_fix(msg, 3, DT), "35 values")


def test_estimate_orientation_and_dynamics_are_validated():
    msg = codecs.encode_estimate(unicycle_estimate())
    msg.pose.pose.orientation.w = 0.3
    rejected(codecs.decode_estimate(msg, 3, DT), "unit quaternion")
    msg = codecs.encode_estimate(unicycle_estimate())
    msg.pose.pose.orientation.x = 0.1
    rejected(codecs.decode_estimate(msg, 3, DT), "about z")
    rejected(codecs.decode_estimate(codecs.encode_estimate(unicycle_estimate()), 3, DT, "linear"), "no heading")
    rejected(codecs.decode_estimate(codecs.encode_estimate(linear_estimate()), 3, DT, "unicycle"), "heading")
    msg = codecs.encode_estimate(linear_estimate())
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = 1.0, 0.0
    rejected(codecs.decode_estimate(msg, 3, DT), "identity")


def _status_edit(edit):
    msg = codecs.encode_detections(detections())
    edit(msg)
    return codecs.decode_detections(msg, 3, DT, ROSTER)


def _set_value(status: int, key: str, value: str):
    def edit(msg):
        for kv in msg.status[status].values:
            if kv.key == key:
                kv.value = value
    return edit


@pytest.mark.parametrize(("edit", "words"), [
    (lambda m: setattr(m.status[0], "name", "ghost/2"), ("status name",)),
    (lambda m: setattr(m.status[0], "name", "robot/-2"), ("status name",)),
    (lambda m: setattr(m.status[0], "name", "robot/4"), ("roster",)),
    (lambda m: setattr(m.status[0], "name", "robot/0"), ("≥ 1",)),
    (lambda m: setattr(m.status[1], "name", "target/3"), ("target's id",)),
    (lambda m: setattr(m.status[2], "name", "robot/2"), ("duplicate detection",)),
    (lambda m: setattr(m.status[0], "hardware_id", "odom"), ("hardware_id",)),
    (lambda m: setattr(m.status[0], "hardware_id", "map"), ("differs from the header",)),
    (lambda m: setattr(m.status[0], "hardware_id", "body"), ("hardware_id",)),
    (_set_value(0, "x", "nan"), ("not finite",)),
    (_set_value(0, "y", "1e7"), ("implausibly large",)),
    (_set_value(0, "x", "one"), ("not a number",)),
    (_set_value(0, "cov_xx", "-1.0"), ("positive semi-definite",)),
    (lambda m: m.status[0].values.pop(), ("keys",)),
    (lambda m: m.status[0].values.append(KeyValue(key="x", value="1.0")), ("duplicate key",)),
    (lambda m: m.status[0].values.append(KeyValue(key="z", value="1.0")), ("keys",)),
    (lambda m: m.status.append(7), ("DiagnosticStatus",)),
    (lambda m: m.status[0].values.append(None), ("KeyValue",)),
])
def test_malformed_detections_are_rejected(edit, words):
    rejected(_status_edit(edit), *words)


def test_detections_must_come_from_the_expected_robot():
    rejected(codecs.decode_detections(codecs.encode_detections(detections()), 4, DT), "frame_id")


@pytest.mark.parametrize(("edit", "words"), [
    (lambda m: m.status[3].values.pop(1), ("point keys",)),
    (lambda m: m.status[3].values.pop(), ("cov_",)),
    (lambda m: [m.status[3].values.pop(2) for _ in range(4)], ("2 ≤ S",)),  # one point left
    (_set_value(3, "px1", "nan"), ("not finite",)),
])
def test_a_malformed_stretch_is_dropped_with_a_reason_and_the_rest_kept(edit, words):
    result = _status_edit(edit)
    assert isinstance(result, Detections), result
    assert result.stretches == () and len(result.items) == 3
    assert len(result.dropped) == 1 and all(w in result.dropped[0] for w in words), result.dropped


def _links_edit(**values):
    msg = codecs.encode_link_table(link_table())
    for kv in msg.status[0].values:
        if kv.key in values:
            kv.value = values[kv.key]
    return codecs.decode_link_table(msg, DT, ROSTER)


@pytest.mark.parametrize(("values", "words"), [
    ({"live": "1,,2"}, ("read like",)),
    ({"live": "1,2,2"}, ("duplicate",)),
    ({"live": "1,2,3,4,5"}, ("roster",)),
    ({"live": "0,1"}, ("read like",)),
    ({"links": "1>2,2>2"}, ("two different live",)),
    ({"links": "1>4"}, ("two different live",)),
    ({"links": "1>2,1>2"}, ("duplicate pair",)),
    ({"links": "1-2"}, ("read like",)),
    ({"live": "9999999999"}, ("out of range",)),
])
def test_malformed_link_tables_are_rejected(values, words):
    rejected(_links_edit(**values), *words)


def test_a_link_table_needs_exactly_one_links_status():
    msg = codecs.encode_link_table(link_table())
    msg.status.append(copy.deepcopy(msg.status[0]))
    rejected(codecs.decode_link_table(msg, DT), "exactly one")
    msg = codecs.encode_link_table(link_table())
    msg.status[0].name = "radio"
    rejected(codecs.decode_link_table(msg, DT), "exactly one")


def _packet_edit(edit, robot_ids=ROSTER, entity_ids=None):
    msg = codecs.encode_consensus_packet(packet())
    edit(msg)
    return codecs.decode_consensus_packet(msg, robot_ids, entity_ids)


def _data_edit(index: int, value: float):
    def edit(msg):
        data = np.asarray(msg.data)
        data[index] = value
        msg.data = array.array("d", data.tobytes())
    return edit


def _dim_edit(i: int, **fields):
    def edit(msg):
        for k, v in fields.items():
            setattr(msg.layout.dim[i], k, v)
    return edit


@pytest.mark.parametrize(("edit", "words"), [
    (_dim_edit(0, label="from"), ("labels",)),
    (lambda m: m.layout.dim.reverse(), ("labels",)),
    (lambda m: m.layout.dim.pop(), ("labels",)),
    (lambda m: m.layout.dim.append(MultiArrayDimension(label="extra")), ("labels",)),
    (_dim_edit(5, size=6), ("values; expected",)),
    (_dim_edit(6, size=3), ("indicator",)),
    (_dim_edit(5, stride=4), ("strides",)),
    (_dim_edit(0, size=4), ("roster",)),
    (_dim_edit(0, size=0), ("roster",)),
    (_dim_edit(4, size=2), ("done",)),
    (_dim_edit(3, size=9), ("degree",)),
    (_dim_edit(1, size=-1), ("out of range",)),
    (_dim_edit(5, size=1001), ("at most",)),
    (lambda m: setattr(m.layout, "data_offset", 3), ("data_offset",)),
    (lambda m: m.data.pop(), ("values; expected",)),
    (_data_edit(3, math.nan), ("non-finite",)),
    (_data_edit(4, math.inf), ("non-finite",)),
    (_data_edit(5, 1e13), ("implausibly large",)),
    (_data_edit(2, 123.0), ("not symmetric",)),
    (_data_edit(1, -5.0), ("positive semi-definite",)),
    (_data_edit(0, 1.5), ("non-negative integers",)),
    (_data_edit(0, -1.0), ("non-negative integers",)),
    (_data_edit(7, 1.0), ("duplicate",)),
    (lambda m: setattr(m.layout, "dim", [1, 2, 3]), ("MultiArrayDimension",)),
    (lambda m: setattr(m, "_data", ["a", "b"]), ("sequence of numbers",)),  # past the setter
])
def test_malformed_consensus_packets_are_rejected(edit, words):
    rejected(_packet_edit(edit), *words)


def test_consensus_entities_can_be_restricted():
    rejected(_packet_edit(lambda m: None, entity_ids={0, 1, 2, 3}), "not expected")
    assert isinstance(_packet_edit(lambda m: None, entity_ids={0, 1, 2, 3, 5}), ConsensusPacket)


def test_an_indefinite_information_block_is_rejected_even_if_its_diagonal_is_positive():
    p = packet()
    info = p.information.copy()
    info[0] = [[1.0, 2.0], [2.0, 1.0]]  # eigenvalues 3 and -1
    rejected(codecs.decode_consensus_packet(codecs.encode_consensus_packet(dataclasses.replace(p, information=info))),
             "positive semi-definite")


@pytest.mark.parametrize(("dynamics", "field", "value", "words"), [
    ("unicycle", "linear.y", 0.5, ("linear.y = 0",)),
    ("linear", "angular.z", 0.5, ("angular.z = 0",)),
    ("linear", "linear.z", 0.5, ("planar",)),
    ("linear", "angular.x", 0.5, ("planar",)),
    ("linear", "linear.x", math.inf, ("not finite",)),
    ("unicycle", "angular.z", -1e9, ("implausibly large",)),
])
def test_malformed_commands_are_rejected(dynamics, field, value, words):
    cmd = unicycle_command() if dynamics == "unicycle" else linear_command()
    msg = codecs.encode_command(cmd, dynamics)
    part, leaf = field.split(".")
    setattr(getattr(msg.twist, part), leaf, value)
    rejected(codecs.decode_command(msg, 3, DT), *words)


def test_a_command_in_the_other_robots_frame_is_rejected():
    msg = codecs.encode_command(unicycle_command(), "unicycle")
    rejected(codecs.decode_command(msg, 4, DT), "frame_id")
    rejected(codecs.decode_command(msg, 3, DT, "linear"), "frame_id")


def test_malformed_cells_goals_and_modes_are_rejected():
    msg = codecs.encode_cell(cell())
    msg.polygon.points.pop()
    rejected(codecs.decode_cell(msg, 3, DT), "vertices")
    msg = codecs.encode_cell(cell())
    msg.polygon.points[0].z = 1.0
    rejected(codecs.decode_cell(msg, 3, DT), "planar")
    msg = codecs.encode_cell(cell())
    msg.polygon.points[1].x = math.nan
    rejected(codecs.decode_cell(msg, 3, DT), "non-finite")
    msg = codecs.encode_goal(goal())
    msg.point.y = -3e6
    rejected(codecs.decode_goal(msg, 3, DT), "implausibly large")
    rejected(codecs.decode_mode(String(data="dancing")), "mode")
    rejected(codecs.decode_mode(String(data="Keep")), "mode")
    rejected(codecs.decode_mode(String(data="keep" + " " * 2000)), "at most")
    assert codecs.decode_cell(codecs.encode_cell(CellPolygon(3, 0, 0.0, np.zeros((0, 2)))), 3, DT).vertices_m.shape == (0, 2)


def test_ready_and_step_announcements_are_validated():
    rejected(codecs.decode_ready(codecs.encode_ready(4), ROSTER), "roster")
    msg = codecs.encode_ready(2)
    msg.frame_id = "map"
    rejected(codecs.decode_ready(msg), "frame_id")
    msg = codecs.encode_step(3, DT)
    msg.frame_id = "robot_1/base_link"
    rejected(codecs.decode_step(msg, DT), "frame_id")
    rejected(codecs.decode_step(codecs.encode_ready(2), DT), "frame_id")


def test_encoders_refuse_records_that_cannot_go_on_the_wire():
    with pytest.raises(ValueError):
        codecs.encode_gps_fix(dataclasses.replace(gps(), covariance_m2=np.eye(3)))
    with pytest.raises(ValueError):
        codecs.encode_estimate(dataclasses.replace(linear_estimate(), heading_rad=1.0))
    with pytest.raises(ValueError):
        codecs.encode_command(unicycle_command(), "holonomic")
    with pytest.raises(ValueError):
        codecs.encode_consensus_packet(dataclasses.replace(packet(), round=-1))
    with pytest.raises(ValueError):
        codecs.encode_mode(ModeStatus("dancing"))


# ---------------------------------------------------------------------------------------------
# Mutations: a decoder never raises


def _leaves(msg, path=()):
    """Yield the path of every field, sequence and sequence element of a message."""
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        here = path + (name,)
        yield here
        if hasattr(value, "get_fields_and_field_types"):
            yield from _leaves(value, here)
        elif isinstance(value, list | array.array) or (isinstance(value, np.ndarray) and value.ndim == 1):
            for i, item in enumerate(value):
                yield here + (i,)
                if hasattr(item, "get_fields_and_field_types"):
                    yield from _leaves(item, here + (i,))


def _get(msg, path):
    for p in path:
        msg = msg[p] if isinstance(p, int) else getattr(msg, p)
    return msg


def _mutate(msg, path, action, value) -> bool:
    """Apply one mutation in place; return False if the message refused it."""
    parent, key = _get(msg, path[:-1]), path[-1]
    try:
        if isinstance(key, int):
            seq = parent
            if action == "delete":
                del seq[key]
            elif action == "duplicate" and not isinstance(seq, np.ndarray):
                seq.insert(key, copy.deepcopy(seq[key]))
            else:
                seq[key] = value
        else:
            setattr(parent, key, value)
    except Exception:
        return False
    return True


VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10.0, 10.0),
    st.integers(-(2**40), 2**40),
    st.integers(-3, 12),
    st.sampled_from(["", "nan", "1e400", "map", "robot_3/base_link", "body", "robot/2", "target/0", "stretch/1",
                     "1,2", "2>1", "keep", "stopped: why", "sender", "entities", "-1", "0.5"]),
    st.text(max_size=8),
    st.none(),
    st.booleans(),
    st.binary(max_size=2),
    st.lists(st.floats(-5.0, 5.0), max_size=3),
)


@settings(derandomize=True, max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(which=st.sampled_from(range(len(CODECS))), data=st.data())
def test_mutated_messages_decode_to_a_valid_record_or_a_rejection(which, data):
    name, make, encode, decode = CODECS[which]
    msg = encode(make())
    for _ in range(data.draw(st.integers(1, 3))):
        paths = list(_leaves(msg))
        path = data.draw(st.sampled_from(paths))
        action = data.draw(st.sampled_from(["set", "set", "set", "delete", "duplicate"]))
        _mutate(msg, path, action, data.draw(VALUES))
    result = decode(msg)  # must not raise
    if isinstance(result, Rejection):
        assert isinstance(result.reason, str) and result.reason
        return
    assert type(result) is type(make())
    if isinstance(result, Detections):  # a malformed stretch is dropped alone, with a reason (never sent on)
        assert all(isinstance(r, str) and r for r in result.dropped)
        result = dataclasses.replace(result, dropped=())
    # A record the decoder accepts is a valid one: it encodes and decodes to itself.
    assert_same(result, decode(wire(encode(result))), heading_ulps=4)


# ---------------------------------------------------------------------------------------------
# Flood packets (exact fusion by flooding)


@pytest.mark.parametrize("done", [False, True])
def test_flood_packet_round_trips_bit_exactly(done):
    p = flood_packet(done)
    assert_same(p, codecs.decode_flood_packet(wire(codecs.encode_flood_packet(p)), ROSTER, {0, 1, 2, 3, 5}))


def test_an_empty_flood_packet_round_trips():
    p = FloodPacket(3, 0, 2, (), (), np.zeros((0, 2, 2)), np.zeros((0, 2)), known_origins=(1, 3), done=True)
    assert_same(p, codecs.decode_flood_packet(wire(codecs.encode_flood_packet(p)), ROSTER))


def test_flood_layout_carries_the_header_as_labelled_dimensions_then_rows_then_known_origins():
    p = flood_packet()
    msg = codecs.encode_flood_packet(p)
    dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
    assert dims == [("sender", 2, 0), ("step", STEP, 0), ("round", 3, 0), ("done", 0, 0), ("records", 6, 8),
                    ("known", 4, 1)]
    data = np.asarray(msg.data)
    assert len(data) == 6 * 8 + 4
    assert data[8] == 1 and data[9] == TARGET_ID and np.array_equal(data[10:14], p.information[1].ravel())
    assert np.array_equal(data[-4:], [1, 2, 3, 5])
    assert isinstance(codecs.decode_consensus_packet(msg), Rejection)  # the two layouts never mix
    assert isinstance(codecs.decode_flood_packet(codecs.encode_consensus_packet(packet())), Rejection)


def _flood_edit(edit, robot_ids=ROSTER, entity_ids=None):
    msg = codecs.encode_flood_packet(flood_packet())
    edit(msg)
    return codecs.decode_flood_packet(msg, robot_ids, entity_ids)


@pytest.mark.parametrize(("edit", "words"), [
    (_dim_edit(0, label="from"), ("labels",)),
    (lambda m: m.layout.dim.pop(), ("labels",)),
    (_dim_edit(4, size=5), ("values; expected",)),
    (_dim_edit(4, stride=7), ("strides",)),
    (_dim_edit(0, size=4), ("roster",)),
    (_dim_edit(3, size=2), ("done",)),
    (_dim_edit(4, size=10**7), ("at most",)),
    (lambda m: setattr(m.layout, "data_offset", 1), ("data_offset",)),
    (_data_edit(3, math.nan), ("non-finite",)),
    (_data_edit(6, 1e13), ("implausibly large",)),
    (_data_edit(3, 123.0), ("not symmetric",)),
    (_data_edit(2, -5.0), ("positive semi-definite",)),
    (_data_edit(0, 1.5), ("origins must be positive integers",)),
    (_data_edit(8 * 3, 1.0), ("grouped by origin",)),  # origins 1, 1, 2, 1, 5, 5
    (_data_edit(1, 1.5), ("entity ids",)),
    (_data_edit(8 + 1, 1.0), ("twice",)),
    (_data_edit(8 * 6, 4.0), ("known origins",)),
    (_data_edit(8 * 6 + 1, 1.0), ("ascending and unique",)),
])
def test_malformed_flood_packets_are_rejected(edit, words):
    rejected(_flood_edit(edit), *words)


def test_flood_origins_and_entities_can_be_restricted():
    rejected(_flood_edit(lambda m: None, robot_ids=(1, 2, 3)), "not robots of the roster")
    rejected(_flood_edit(lambda m: None, entity_ids={0, 1, 2}), "not expected")
    assert isinstance(_flood_edit(lambda m: None, entity_ids={0, 1, 2, 5}), FloodPacket)


def test_flood_records_and_the_sender_must_be_known_origins():
    p = dataclasses.replace(flood_packet(), known_origins=(1, 2, 3))
    rejected(codecs.decode_flood_packet(codecs.encode_flood_packet(p)), "not among the known origins")
    p = dataclasses.replace(flood_packet(), known_origins=(1, 3, 5))
    rejected(codecs.decode_flood_packet(codecs.encode_flood_packet(p)), "sender 2 is not among")


def test_the_flood_encoder_refuses_ungrouped_rows():
    p = flood_packet()
    with pytest.raises(ValueError):
        codecs.encode_flood_packet(dataclasses.replace(p, origin_ids=tuple(reversed(p.origin_ids))))


# ---------------------------------------------------------------------------------------------
# Serialised consensus and flood packets (the robots' raw publications and subscriptions)


@pytest.mark.parametrize(("make", "encode", "serialize", "decode"), [
    (packet, codecs.encode_consensus_packet, codecs.serialize_consensus_packet, codecs.decode_consensus_packet),
    (flood_packet, codecs.encode_flood_packet, codecs.serialize_flood_packet, codecs.decode_flood_packet),
], ids=["consensus", "flood"])
def test_serialised_packets_are_what_rclpy_serialises_and_decode_alike(make, encode, serialize, decode):
    p = make()
    raw = serialize(p)
    ours = rclpy_serialization.deserialize_message(raw, Float64MultiArray)
    theirs = encode(p)
    assert [(d.label, d.size, d.stride) for d in ours.layout.dim] == [(d.label, d.size, d.stride)
                                                                      for d in theirs.layout.dim]
    assert np.array_equal(np.asarray(ours.data), np.asarray(theirs.data))
    assert len(raw) == len(rclpy_serialization.serialize_message(theirs))
    assert_same(p, decode(raw, ROSTER))
    assert_same(p, decode(rclpy_serialization.serialize_message(theirs), ROSTER))


@settings(derandomize=True, max_examples=300, deadline=None)
@given(labels=st.lists(st.text(max_size=9), max_size=7), data=st.lists(st.floats(), max_size=20),
       sizes=st.lists(st.integers(0, 2**32 - 1), min_size=7, max_size=7), offset=st.integers(0, 3))
def test_the_cdr_packer_and_parser_agree_with_rclpy(labels, data, sizes, offset):
    from encircle_msgs_py.cdr import pack_multiarray, unpack_multiarray

    labels = [label.replace("\x00", "") for label in labels]
    dims = [MultiArrayDimension(label=label, size=s, stride=s // 2) for label, s in zip(labels, sizes, strict=False)]
    msg = Float64MultiArray(layout=MultiArrayLayout(dim=dims, data_offset=offset), data=data)
    raw = rclpy_serialization.serialize_message(msg)
    parsed = unpack_multiarray(raw)
    assert parsed.labels == tuple(labels) and parsed.sizes == tuple(d.size for d in dims)
    assert parsed.strides == tuple(d.stride for d in dims) and parsed.data_offset == offset
    assert np.array_equal(parsed.data, np.asarray(data, dtype=float), equal_nan=True)
    ours = pack_multiarray(labels, parsed.sizes, parsed.strides, np.asarray(data, dtype=float), offset)
    assert len(ours) == len(raw)
    back = rclpy_serialization.deserialize_message(ours, Float64MultiArray)
    assert [d.label for d in back.layout.dim] == labels
    assert np.array_equal(np.asarray(back.data), np.asarray(data, dtype=float), equal_nan=True)


@settings(derandomize=True, max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(which=st.sampled_from(["consensus", "flood"]), data=st.data())
def test_mutated_serialised_packets_decode_exactly_as_the_messages_do(which, data):
    name, make, encode, decode = next(c for c in CODECS if c[0] == which)
    msg = encode(make())
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(list(_leaves(msg))))
        _mutate(msg, path, data.draw(st.sampled_from(["set", "set", "delete", "duplicate"])), data.draw(VALUES))
    try:
        raw = rclpy_serialization.serialize_message(msg)
    except Exception:  # the mutation made the message unserialisable: nothing goes on the wire
        return
    # What a typed subscriber receives (a bool size, say, arrives as an int) against the raw path.
    received = rclpy_serialization.deserialize_message(raw, Float64MultiArray)
    typed, serialised = decode(received), decode(raw)
    assert isinstance(typed, Rejection) == isinstance(serialised, Rejection), (typed, serialised)
    if not isinstance(typed, Rejection):
        assert_same(typed, serialised)


@pytest.mark.parametrize("cut", [0, 3, 4, 15, 16, 40, -9, -8, -1])
def test_truncated_or_garbage_bytes_are_rejected(cut):
    raw = codecs.serialize_consensus_packet(packet())
    rejected(codecs.decode_consensus_packet(raw[:cut] if cut else b""), "ConsensusPacket")
    rejected(codecs.decode_flood_packet(raw), "labels")
    garbage = bytes(np.random.default_rng(abs(cut)).integers(0, 256, 200, dtype=np.uint8))
    rejected(codecs.decode_consensus_packet(garbage), "ConsensusPacket")


@pytest.mark.parametrize("flood", [False, True])
def test_a_round_decoded_at_once_equals_each_packet_decoded_alone(flood):
    make, serialize = (flood_packet, codecs.serialize_flood_packet) if flood else (packet, codecs.serialize_consensus_packet)
    decode = codecs.decode_flood_packet if flood else codecs.decode_consensus_packet
    good = [serialize(make()) for _ in range(4)]
    asymmetric = codecs.encode_flood_packet(make()) if flood else codecs.encode_consensus_packet(make())
    _data_edit(3 if flood else 2, 123.0)(asymmetric)
    indefinite = codecs.encode_flood_packet(make()) if flood else codecs.encode_consensus_packet(make())
    _data_edit(2 if flood else 1, -5.0)(indefinite)
    msgs = [good[0], asymmetric, good[1], b"junk", indefinite, good[2], good[3]]
    together = codecs.decode_packets(msgs, flood=flood, robot_ids=ROSTER)
    alone = [decode(m, ROSTER) for m in msgs]
    for a, b in zip(together, alone, strict=True):
        if isinstance(b, Rejection):
            assert isinstance(a, Rejection) and a.reason == b.reason
        else:
            assert_same(b, a)
    assert [isinstance(p, Rejection) for p in together] == [False, True, False, True, True, False, False]


# ---------------------------------------------------------------------------------------------
# Systematic fuzzing, decoder by decoder: wrong lengths, NaN, inf, huge values, wrong ids,
# stale or future stamps, wrong frames and garbage bytes. A decoder returns a valid record or a
# Rejection naming its record, never raises, and never lets a non-finite number through.


def cell_stages() -> codecs.CellStages:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    return codecs.CellStages(3, STEP, T, {"raw": square * 2.0, "encumbrance": square * 1.5, "final": square})


def _encode_stages(s: codecs.CellStages):
    return codecs.encode_cell_stages(s.robot_id, s.step, s.stamp_s, **s.stages)


# (name, record factory, encode, decode, the reason's prefix) for every decoder of codecs.py.
FUZZED = [(*c, {"consensus": "ConsensusPacket", "flood": "FloodPacket", "links": "LinkTable", "goal": "GoalPoint",
                "cell": "CellPolygon", "mode": "ModeStatus", "detections": "Detections", "gps": "GpsFix",
                "target": "TargetEstimate"}.get(c[0], "Command" if c[0].startswith("cmd") else "Estimate"))
          for c in CODECS] + [
    ("step", lambda: STEP, lambda k: codecs.encode_step(k, DT), lambda m: codecs.decode_step(m, DT), "step"),
    ("ready", lambda: 3, codecs.encode_ready, lambda m: codecs.decode_ready(m, ROSTER), "ready"),
    ("cell_stages", cell_stages, _encode_stages, lambda m: codecs.decode_cell_stages(m, 3, DT), "CellStages"),
]
FUZZED_IDS = [f[0] for f in FUZZED]
_SAMPLES: dict[str, object] = {}


def _sample(name, make, encode):
    """Return a fresh copy of one fixed encoded record per codec (the factories draw random numbers)."""
    if name not in _SAMPLES:
        _SAMPLES[name] = encode(make())
    return copy.deepcopy(_SAMPLES[name])

SPECIAL_FLOATS = st.sampled_from([math.nan, -math.nan, math.inf, -math.inf, 1e300, -1e300, 1e12, -1e12, 1e6, -1e6,
                                  9.99e5, 5e-324, -0.0, 0.0, 1.0, -1.0, float(2**31), float(2**32), 1e-300])
SPECIAL_INTS = st.sampled_from([0, 1, -1, 2, 3, 4, 5, 99, 2**31 - 1, 2**31, 2**32 - 1, 2**32, 2**63 - 1, -(2**31)])
SPECIAL_TEXT = st.sampled_from(["", "nan", "inf", "-inf", "1e400", "-0", "0x10", "1_000", " 1", "map", "odom",
                                "robot_3/base_link", "robot_4/base_link", "robot_0/base_link", "robot_99/base_link",
                                "body", "robot/4", "robot/3", "target/1", "obstacle/0", "stretch/0", "links",
                                "1,2,3,5", "1,1", "1>1", "1>9", "9>1", "keep", "search: ok", "failed:", "\x00",
                                "é", "x" * 2000, "9" * 70, "sender", "entities", "known"])
BAD_VALUES = st.one_of(VALUES, SPECIAL_FLOATS, SPECIAL_INTS, SPECIAL_TEXT)


def _numeric_leaves(msg):
    return [p for p in _leaves(msg) if isinstance(_get(msg, p), float | int) and not isinstance(_get(msg, p), bool)]


def _finite(value) -> bool:
    """Return whether every number in a decoded record (or int) is finite."""
    if isinstance(value, bool | str | type(None)):
        return True
    if isinstance(value, int | float | np.floating | np.integer):
        return math.isfinite(value)
    if isinstance(value, np.ndarray):
        return bool(np.all(np.isfinite(value)))
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, tuple | list | frozenset):
        return all(_finite(v) for v in value)
    if dataclasses.is_dataclass(value):
        return all(_finite(getattr(value, f.name)) for f in dataclasses.fields(value))
    return True


def _assert_same_record(a, b) -> None:
    if isinstance(a, int):
        assert a == b
    elif isinstance(a, codecs.CellStages):
        assert (a.robot_id, a.step, a.stamp_s) == (b.robot_id, b.step, b.stamp_s)
        assert a.stages.keys() == b.stages.keys()
        assert all(np.array_equal(a.stages[k], b.stages[k]) for k in a.stages)
    else:
        assert_same(a, b, heading_ulps=4)


def _check_decoded(result, make, encode, decode, prefix) -> bool:
    """Check one decoder's answer to a fuzzed message; return whether it was accepted."""
    if isinstance(result, Rejection):
        assert isinstance(result.reason, str) and result.reason.startswith(f"{prefix}: "), result.reason
        return False
    assert type(result) is type(make())
    assert _finite(result), result
    if isinstance(result, Detections):  # a malformed stretch is dropped alone, with a reason (never sent on)
        assert all(isinstance(r, str) and r for r in result.dropped)
        result = dataclasses.replace(result, dropped=())
    # An accepted record is a valid one: it goes back on the wire and decodes to itself.
    _assert_same_record(result, decode(wire(encode(result))))
    return True


@pytest.mark.parametrize(("name", "make", "encode", "decode", "prefix"), FUZZED, ids=FUZZED_IDS)
@settings(derandomize=True, max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_every_decoder_survives_fuzzed_fields(name, make, encode, decode, prefix, data):
    msg = _sample(name, make, encode)
    for _ in range(data.draw(st.integers(1, 4), label="mutations")):
        numeric = _numeric_leaves(msg)
        kind = data.draw(st.sampled_from(["any", "any", "number", "scale", "delete", "duplicate"]), label="kind")
        if kind in ("number", "scale") and numeric:
            path = data.draw(st.sampled_from(numeric), label="path")
            value = (data.draw(st.one_of(SPECIAL_FLOATS, SPECIAL_INTS), label="value") if kind == "number"
                     else float(_get(msg, path)) * data.draw(st.sampled_from([1e300, -1e6, 1e13, math.inf, 2.0, -1.0])))
            _mutate(msg, path, "set", value)
        else:
            path = data.draw(st.sampled_from(list(_leaves(msg))), label="path")
            action = "set" if kind in ("any", "number", "scale") else kind
            _mutate(msg, path, action, data.draw(BAD_VALUES, label="value"))
    _check_decoded(decode(msg), make, encode, decode, prefix)  # must not raise


def _mutate_bytes(raw: bytes, data) -> bytes:
    b = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 3), label="byte edits")):
        kind = data.draw(st.sampled_from(["flip", "set", "truncate", "insert", "splice", "extend"]), label="kind")
        at = data.draw(st.integers(0, max(len(b) - 1, 0)), label="at")
        if kind == "flip" and b:
            b[at] ^= 1 << data.draw(st.integers(0, 7))
        elif kind == "set" and b:
            b[at] = data.draw(st.sampled_from([0x00, 0xFF, 0x7F, 0x80, 0xF0]))
        elif kind == "truncate":
            del b[at:]
        elif kind == "insert":
            b[at:at] = data.draw(st.binary(min_size=1, max_size=16))
        elif kind == "splice":
            # A NaN, an inf, all ones, a huge uint32 length, zeros: over whatever was there.
            b[at:at + 8] = data.draw(st.sampled_from([b"\x00\x00\x00\x00\x00\x00\xf8\x7f",
                                                      b"\x00\x00\x00\x00\x00\x00\xf0\x7f", b"\xff" * 8,
                                                      b"\xff\xff\xff\x7f", b"\x00" * 8]))
        else:
            b += data.draw(st.binary(max_size=64))
    return bytes(b)


@pytest.mark.parametrize(("name", "make", "encode", "decode", "prefix"), FUZZED, ids=FUZZED_IDS)
@settings(derandomize=True, max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_every_decoder_survives_garbled_bytes_on_the_wire(name, make, encode, decode, prefix, data):
    msg = _sample(name, make, encode)
    raw = _mutate_bytes(rclpy_serialization.serialize_message(msg), data)
    try:
        received = rclpy_serialization.deserialize_message(raw, type(msg))
    except Exception:  # rmw drops a sample it cannot deserialise: no callback, nothing to decode
        received = None
    if received is not None:
        _check_decoded(decode(received), make, encode, decode, prefix)
    if name in ("consensus", "flood"):  # the robots' raw subscription hands the bytes over as they came
        _check_decoded(decode(raw), make, encode, decode, prefix)
        assert isinstance(codecs.decode_packets([raw], flood=name == "flood", robot_ids=ROSTER)[0],
                          ConsensusPacket | FloodPacket | Rejection)
        head = codecs.peek_packet(raw, flood=name == "flood")
        assert head is None or (len(head) == 3 and all(isinstance(v, int) and v >= 0 for v in head))
        sender = codecs.packet_sender(raw)
        assert sender is None or 0 <= sender < 2**32


@settings(derandomize=True, max_examples=300, deadline=None)
@given(raw=st.one_of(st.binary(max_size=300),
                     st.binary(max_size=300).map(lambda b: b"\x00\x01\x00\x00" + b),
                     st.binary(max_size=64).map(lambda b: codecs.serialize_consensus_packet(packet())[:40] + b)))
def test_garbage_bytes_never_raise_in_the_raw_consensus_path(raw):
    from encircle_msgs_py.cdr import unpack_multiarray

    for flood in (False, True):
        assert codecs.peek_packet(raw, flood) is None or isinstance(codecs.peek_packet(raw, flood), tuple)
        results = codecs.decode_packets([raw, raw], flood=flood, robot_ids=ROSTER)
        assert all(isinstance(r, Rejection) for r in results)
    codecs.packet_sender(raw)
    rejected(codecs.decode_consensus_packet(raw, ROSTER), "ConsensusPacket")
    rejected(codecs.decode_flood_packet(raw, ROSTER), "FloodPacket")
    try:
        unpack_multiarray(raw)
    except ValueError:  # its contract: ValueError (and only that) on anything malformed
        pass


@settings(derandomize=True, max_examples=200, deadline=None)
@given(sender=st.one_of(st.integers(0, 2**32 - 1), SPECIAL_INTS.filter(lambda i: 0 <= i < 2**32),
                        st.sampled_from(ROSTER)),
       flood=st.booleans())
def test_a_packet_is_accepted_only_from_a_robot_of_the_roster(sender, flood):
    msg = codecs.encode_flood_packet(flood_packet()) if flood else codecs.encode_consensus_packet(packet())
    msg.layout.dim[0].size = sender
    if flood:  # the sender must also be one of its known origins
        known = sorted({1, 2, 3, 5, sender} - {0})
        msg.layout.dim[5].size = len(known)
        msg.data = array.array("d", np.concatenate([np.asarray(msg.data)[:-4], known]).tobytes())
    decode = codecs.decode_flood_packet if flood else codecs.decode_consensus_packet
    accepted = not isinstance(decode(msg, ROSTER), Rejection)
    assert accepted == (sender in ROSTER)
    raw = rclpy_serialization.serialize_message(msg)
    assert (not isinstance(decode(raw, ROSTER), Rejection)) == accepted


@settings(derandomize=True, max_examples=200, deadline=None)
@given(entity=st.one_of(st.integers(-3, 12), SPECIAL_INTS), kind=st.sampled_from(["robot", "target", "obstacle"]))
def test_a_detection_is_accepted_only_with_a_valid_id(entity, kind):
    msg = codecs.encode_detections(Detections(3, STEP, T, detections().items[:1], frame="body"))
    msg.status[0].name = f"{kind}/{entity}"
    result = codecs.decode_detections(msg, 3, DT, ROSTER)
    valid = {"robot": entity in ROSTER, "target": entity == TARGET_ID, "obstacle": 1 <= entity <= codecs.MAX_ID}[kind]
    assert isinstance(result, Detections) == valid, (kind, entity, result)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(live=st.lists(st.one_of(st.integers(-2, 9), SPECIAL_INTS), max_size=6))
def test_a_link_table_is_accepted_only_over_live_robots_of_the_roster(live):
    msg = codecs.encode_link_table(LinkTable(STEP, T, (), frozenset()))
    msg.status[0].values[0].value = ",".join(str(i) for i in live)
    result = codecs.decode_link_table(msg, DT, ROSTER)
    assert isinstance(result, LinkTable) == (len(set(live)) == len(live) and set(live) <= set(ROSTER))


@pytest.mark.parametrize(("name", "make", "encode", "decode", "prefix"),
                         [f for f in FUZZED if f[0] not in ("consensus", "flood", "mode", "ready")],
                         ids=[i for i in FUZZED_IDS if i not in ("consensus", "flood", "mode", "ready")])
@settings(derandomize=True, max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(sec=st.one_of(st.integers(0, 2**31 - 1), st.sampled_from([0, 1, 2**31 - 1])),
       nanosec=st.one_of(st.integers(0, 10**9 - 1), st.sampled_from([0, 999, 1000, 1001, 10**8, 10**8 + 1001])))
def test_any_stamp_is_rejected_or_read_as_a_step_on_the_grid(name, make, encode, decode, prefix, sec, nanosec):
    """Stale and future stamps on the grid decode (the nodes drop them by step); any other is rejected."""
    msg = encode(make())
    header = msg if name == "step" else (msg.markers[0].header if name == "cell_stages" else msg.header)
    if name == "cell_stages":
        for m in msg.markers:
            m.header.stamp = Time(sec=sec, nanosec=nanosec)
    else:
        header.stamp = Time(sec=sec, nanosec=nanosec)
    result = decode(msg)
    ns = sec * NS_PER_S + nanosec
    if isinstance(result, Rejection):
        assert "grid" in result.reason
        assert abs(ns - round(round(ns / (DT * 1e9)) * DT * 1e9)) > codecs.STAMP_TOLERANCE_NS
        return
    step = result if isinstance(result, int) else result.step
    assert abs(round(codecs.sim_time_s(step, DT) * 1e9) - ns) <= codecs.STAMP_TOLERANCE_NS
    if not isinstance(result, int):
        assert result.stamp_s == codecs.sim_time_s(step, DT)


NS_PER_S = codecs.NS_PER_S


@pytest.mark.parametrize(("name", "make", "encode", "decode", "prefix"), FUZZED, ids=FUZZED_IDS)
@pytest.mark.parametrize("garbage", [None, b"\x00\x01\x00\x00junk", 1.5, math.nan, [], {}, object()])
def test_every_decoder_rejects_what_is_not_its_message(name, make, encode, decode, prefix, garbage):
    if name in ("consensus", "flood") and isinstance(garbage, bytes):
        rejected(decode(garbage), prefix)
        return
    rejected(decode(garbage), f"{prefix}: ", "expected")
