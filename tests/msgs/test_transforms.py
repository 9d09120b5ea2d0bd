"""The robot's TF (map → robot_<i>/base_link) is its own estimate's pose, at the estimate's stamp."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="geometry_msgs comes with rclpy (requirements/ros-wheels.txt)")

from encircle_msgs_py.records import Estimate  # noqa: E402
from encircle_msgs_py.transforms import tf_message_type, transform_from_estimate  # noqa: E402

from encircle_msgs_py import codecs, topics  # noqa: E402

DT = 0.1


def test_a_unicycles_transform_is_its_estimated_pose_in_map():
    e = Estimate(4, 7, codecs.sim_time_s(7, DT), np.array([3.0, -2.5]), 1.25, np.eye(3) * 0.1)
    msg = codecs.encode_estimate(e)
    tf = transform_from_estimate(msg, 4)
    assert (tf.header.frame_id, tf.child_frame_id) == (topics.MAP_FRAME, "robot_4/base_link")
    assert tf.header.stamp == msg.header.stamp
    assert (tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z) == (3.0, -2.5, 0.0)
    q = tf.transform.rotation
    assert math.isclose(2.0 * math.atan2(q.z, q.w), 1.25, abs_tol=1e-15) and (q.x, q.y) == (0.0, 0.0)


def test_a_linear_robots_transform_has_no_rotation():
    e = Estimate(2, 3, codecs.sim_time_s(3, DT), np.array([1.0, 2.0]), None, np.eye(2))
    q = transform_from_estimate(codecs.encode_estimate(e), 2).transform.rotation
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)


def test_tf_message_type_is_tf2_msgs_where_installed():
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        assert tf_message_type() is None  # the PyPI wheels: the robot node publishes no TF
    else:
        assert tf_message_type() is TFMessage
