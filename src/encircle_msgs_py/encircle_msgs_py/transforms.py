"""A robot's pose for RViz and tf2: the transform map → ``robot_<i>/base_link`` of its own estimate.

The robot node publishes it on ``/tf`` where ``tf2_msgs`` is installed (any ROS 2 install); the
PyPI wheels the project venv uses have no tf2_msgs, so there it publishes no TF and RViz shows
the robots from ``/world/markers`` and the estimates from ``/robot_<i>/estimate`` only.
"""

from __future__ import annotations

from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped

from . import topics


def tf_message_type() -> type | None:
    """Return ``tf2_msgs.msg.TFMessage``, or None where tf2_msgs is not installed."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


def transform_from_estimate(estimate: PoseWithCovarianceStamped, robot_id: int) -> TransformStamped:
    """Return map → ``robot_<id>/base_link`` at the estimate's stamp and pose (a linear robot: no rotation)."""
    out = TransformStamped()
    out.header.stamp = estimate.header.stamp
    out.header.frame_id = topics.MAP_FRAME
    out.child_frame_id = topics.base_link(robot_id)
    p, q = estimate.pose.pose.position, estimate.pose.pose.orientation
    out.transform.translation.x, out.transform.translation.y, out.transform.translation.z = p.x, p.y, p.z
    out.transform.rotation.x, out.transform.rotation.y = q.x, q.y
    out.transform.rotation.z, out.transform.rotation.w = q.z, q.w
    return out
