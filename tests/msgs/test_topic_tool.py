"""``encircle topic list|echo|hz`` against a live publisher in this process."""

from __future__ import annotations

import threading

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from encircle_msgs_py.records import Command, GpsFix  # noqa: E402
from geometry_msgs.msg import TwistStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from encircle_msgs_py import codecs, qos, topic_tool  # noqa: E402

pytestmark = pytest.mark.ros

CHATTER = "/encircle_test/chatter"
CMD = "/encircle_test/robot_3/cmd_vel"
TEXT = "hello encircle"
COMMAND = Command(3, 15, codecs.sim_time_s(15, 0.1), np.array([1.25, 0.0]), -0.5)

TWIST_YAML = """\
header:
  stamp:
    sec: 1
    nanosec: 500000000
  frame_id: robot_3/base_link
twist:
  linear:
    x: 1.25
    y: 0.0
    z: 0.0
  angular:
    x: 0.0
    y: 0.0
    z: -0.5
---
"""


@pytest.fixture(scope="module")
def publisher():
    """Publish a latched String and a 20 Hz TwistStamped from a private context in a thread."""
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("encircle_test_publisher", context=context)
    chatter = node.create_publisher(String, CHATTER, qos.LATCHED)
    cmd = node.create_publisher(TwistStamped, CMD, qos.COMMAND)
    chatter.publish(String(data=TEXT))
    node.create_timer(0.05, lambda: cmd.publish(codecs.encode_command(COMMAND, "unicycle")))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    yield
    stop.set()
    thread.join(timeout=5.0)
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown(context=context)


@pytest.mark.slow
def test_list_prints_every_topic_with_its_type_sorted(publisher, capsys):
    assert topic_tool.main(["list", "--spin-time", "1.5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert f"{CHATTER} [std_msgs/msg/String]" in lines
    assert f"{CMD} [geometry_msgs/msg/TwistStamped]" in lines
    assert lines == sorted(lines)


@pytest.mark.slow
def test_echo_once_prints_a_latched_message_as_yaml(publisher, capsys):
    assert topic_tool.main(["echo", CHATTER, "--once", "--timeout", "5"]) == 0
    assert capsys.readouterr().out == f"data: {TEXT}\n---\n"


@pytest.mark.slow
def test_echo_prints_nested_fields_like_ros2_topic_echo(publisher, capsys):
    assert topic_tool.main(["echo", CMD.lstrip("/"), "--count", "2", "--timeout", "5"]) == 0
    assert capsys.readouterr().out == TWIST_YAML * 2


@pytest.mark.slow
def test_hz_prints_rate_statistics(publisher, capsys):
    assert topic_tool.main(["hz", CMD, "--duration", "2"]) == 0
    out = capsys.readouterr().out
    assert "average rate: " in out
    for word in ("min: ", "max: ", "std dev: ", "window: "):
        assert word in out


@pytest.mark.slow
def test_echo_of_a_missing_topic_fails_after_its_timeout(publisher, capsys):
    assert topic_tool.main(["echo", "/encircle_test/nobody", "--once", "--timeout", "0.5"]) == 1
    assert "not found" in capsys.readouterr().err


def test_bad_arguments_exit_with_status_2(capsys):
    assert topic_tool.main(["echo"]) == 2
    assert topic_tool.main(["hz", CMD, "--duration", "-1"]) == 2


def test_yaml_form_matches_ros2_for_bytes_arrays_and_empty_strings():
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name="links", message="", values=[])
    assert topic_tool.message_to_yaml(status) == "level: \"\\x01\"\nname: links\nmessage: ''\nhardware_id: ''\nvalues: []\n"
    pose = codecs.encode_gps_fix(GpsFix(1, 0, 0.0, np.zeros(2), np.eye(2)))
    text = topic_tool.message_to_yaml(pose)
    assert "  covariance:\n  - 1.0\n  - 0.0\n" in text and text.count("\n  - ") == 36
