"""The robots' watch outputs as the world hears them: serialised messages, decoded by topic name.

The world subscribes to them raw (it records the bytes as they came) and decodes them later
with ``decode_watch_output``; ``WATCH_OUTPUTS`` names each topic's message type.
"""

from __future__ import annotations

from geometry_msgs.msg import PointStamped, PolygonStamped, PoseWithCovarianceStamped
from rclpy.serialization import deserialize_message
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from .cell_stages import decode_cell_stages
from .poses import decode_estimate, decode_target_estimate
from .robot_outputs import decode_cell, decode_goal, decode_mode
from .wire import DynamicsKind, Rejection

WATCH_OUTPUTS = {"estimate": PoseWithCovarianceStamped, "target_estimate": PoseWithCovarianceStamped,
                 "goal": PointStamped, "cell": PolygonStamped, "mode": String, "cell_stages": MarkerArray}
_DECODERS = {"target_estimate": decode_target_estimate, "goal": decode_goal, "cell": decode_cell,
             "cell_stages": decode_cell_stages}


def decode_watch_output(name: str, raw: bytes, robot_id: int, dt_s: float,
                        dynamics: DynamicsKind) -> object | Rejection:
    """Decode robot ``robot_id``'s serialised output on its topic ``name`` (a key of ``WATCH_OUTPUTS``)."""
    msg = deserialize_message(raw, WATCH_OUTPUTS[name])
    if name == "estimate":
        return decode_estimate(msg, robot_id, dt_s, dynamics)
    if name == "mode":
        return decode_mode(msg)
    return _DECODERS[name](msg, robot_id, dt_s)
