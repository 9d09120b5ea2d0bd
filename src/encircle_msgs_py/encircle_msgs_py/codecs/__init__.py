"""Codecs between the encircle records and standard ROS 2 messages.

Every record has an ``encode_<record>(record, ...) -> msg`` and a
``decode_<record>(msg, ...) -> record | Rejection``. Encoders trust their input (it comes from
our own cores) and raise ``ValueError`` on a record that cannot go on the wire. Decoders trust
nothing: a malformed message (wrong type, wrong frame or label, non-finite or implausible
numbers, an asymmetric or indefinite covariance, an unknown id, a stamp off the step grid)
decodes to a ``Rejection`` with a reason, and no decoder ever raises.

| record | message | frame |
|---|---|---|
| ``GpsFix`` | geometry_msgs/PoseWithCovarianceStamped | ``map`` |
| ``Detections`` | diagnostic_msgs/DiagnosticArray | ``robot_<i>/base_link`` (unicycle) or ``map`` (linear) |
| ``LinkTable`` | diagnostic_msgs/DiagnosticArray | ``""`` (not spatial) |
| ``ConsensusPacket`` | std_msgs/Float64MultiArray | (unstamped; carries step and round) |
| ``FloodPacket`` | std_msgs/Float64MultiArray (other labels) | (unstamped; carries step and round) |
| ``Command`` | geometry_msgs/TwistStamped | ``robot_<i>/base_link`` (unicycle) or ``map`` (linear) |
| ``Estimate`` | geometry_msgs/PoseWithCovarianceStamped | ``map`` |
| ``TargetEstimate`` | geometry_msgs/PoseWithCovarianceStamped | ``map`` |
| ``GoalPoint`` | geometry_msgs/PointStamped | ``map`` |
| ``CellPolygon`` | geometry_msgs/PolygonStamped (float32 vertices) | ``map`` |
| ``ModeStatus`` | std_msgs/String (``"mode"`` or ``"mode: reason"``, unstamped) | |
| ``CellStages`` | visualization_msgs/MarkerArray (closed LINE_STRIPs ``raw``, ``encumbrance``, ``final``) | ``map`` |
| step announcement | std_msgs/Header (stamp of the step) | ``map`` |
| ready announcement | std_msgs/Header | ``robot_<i>/base_link`` |

Time: step k is stamped t_k = k·dt_s (``sim_time_s``), written as integer nanoseconds
round(t·1e9). A decoder takes ``dt_s``, recovers k = round(t/dt) (rejecting stamps more than
``STAMP_TOLERANCE_NS`` off the grid) and returns ``stamp_s = k·dt_s``, so records whose stamp
is ``sim_time_s(step, dt_s)`` round-trip bit-exactly. Floats round-trip bit-exactly everywhere
except cells (float32 on the wire) and headings (a yaw quaternion, exact to one ulp).

Covariances in PoseWithCovariance use the row-major 6×6 layout over (x, y, z, roll, pitch,
yaw): the x, y block sits at flat indices 0, 1, 6, 7, the yaw row and column at 5 and 30..35.
Every other entry is 0 (z, roll and pitch are not estimated), except that an estimate without
heading (a linear robot) marks its yaw variance (index 35) with ``UNKNOWN_VARIANCE`` (1e9 rad²,
"unknown": PoseWithCovariance defines no "no data" mark, and a huge variance is what RViz and
other consumers read as "no information"). Decoders also accept the -1 of older recordings.

The codecs live in one module per family (``wire``: what they share; ``stamps``, ``poses``,
``detections``, ``links``, ``consensus``, ``robot_outputs``, ``announcements``, ``cell_stages``,
``step_inputs``: the world's messages of a step, ``watch``: the robots' serialised watch
outputs, decoded by topic name);
every name is imported from here as ``encircle_msgs_py.codecs.<name>``.
"""

from __future__ import annotations

from .announcements import decode_ready, decode_step, encode_clock, encode_ready, encode_step, encode_summary
from .cell_stages import CELL_STAGE_STEPS, CELL_STAGES, CellStages, decode_cell_stages, encode_cell_stages
from .consensus import (
    CONSENSUS_LABELS,
    CONSENSUS_ROW,
    CONSENSUS_ROW_FIELDS,
    FLOOD_LABELS,
    FLOOD_ROW,
    FLOOD_ROW_FIELDS,
    decode_consensus_packet,
    decode_flood_packet,
    decode_packets,
    encode_consensus_packet,
    encode_flood_packet,
    packet_sender,
    peek_packet,
    serialize_consensus_packet,
    serialize_flood_packet,
)
from .detections import FRAMES, KINDS, STRETCH, decode_detections, detections_frame_id, encode_detections
from .links import (
    LINK_TABLE_FRAME,
    LINKS_STATUS,
    RADIO_HARDWARE_ID,
    RECEPTION_STATUS,
    decode_link_table,
    decode_reception,
    encode_link_table,
    encode_reception,
)
from .poses import (
    LEGACY_UNKNOWN_VARIANCE,
    UNKNOWN_VARIANCE,
    decode_estimate,
    decode_gps_fix,
    decode_target_estimate,
    encode_estimate,
    encode_gps_fix,
    encode_target_estimate,
    quaternion_from_yaw,
    yaw_from_quaternion,
    yaw_variance_unknown,
)
from .robot_outputs import (
    MODES,
    CellPolygon,
    GoalPoint,
    ModeStatus,
    ReportMessages,
    command_frame,
    decode_cell,
    decode_command,
    decode_goal,
    decode_mode,
    encode_cell,
    encode_command,
    encode_goal,
    encode_mode,
    encode_report,
)
from .stamps import (
    MAX_STAMP_S,
    NS_PER_S,
    STAMP_TOLERANCE_NS,
    nanoseconds_from_stamp,
    seconds_from_stamp,
    sim_time_s,
    stamp_from_seconds,
    step_from_stamp,
)
from .step_inputs import StepInputs, encode_step_inputs
from .watch import WATCH_OUTPUTS, decode_watch_output
from .wire import (
    MAX_ABS_COVARIANCE,
    MAX_ABS_INFORMATION,
    MAX_ABS_M,
    MAX_ENTITIES,
    MAX_ID,
    MAX_STATUSES,
    MAX_TEXT,
    MAX_VERTICES,
    SYMMETRY_TOLERANCE,
    DynamicsKind,
    Rejection,
    serialize,
)

__all__ = [
    "CELL_STAGES",
    "CELL_STAGE_STEPS",
    "CONSENSUS_LABELS",
    "CONSENSUS_ROW",
    "CONSENSUS_ROW_FIELDS",
    "CellPolygon",
    "CellStages",
    "DynamicsKind",
    "FLOOD_LABELS",
    "FLOOD_ROW",
    "FLOOD_ROW_FIELDS",
    "FRAMES",
    "GoalPoint",
    "KINDS",
    "LEGACY_UNKNOWN_VARIANCE",
    "LINKS_STATUS",
    "LINK_TABLE_FRAME",
    "MAX_ABS_COVARIANCE",
    "MAX_ABS_INFORMATION",
    "MAX_ABS_M",
    "MAX_ENTITIES",
    "MAX_ID",
    "MAX_STAMP_S",
    "MAX_STATUSES",
    "MAX_TEXT",
    "MAX_VERTICES",
    "MODES",
    "ModeStatus",
    "NS_PER_S",
    "RADIO_HARDWARE_ID",
    "RECEPTION_STATUS",
    "Rejection",
    "ReportMessages",
    "STAMP_TOLERANCE_NS",
    "STRETCH",
    "StepInputs",
    "SYMMETRY_TOLERANCE",
    "UNKNOWN_VARIANCE",
    "WATCH_OUTPUTS",
    "command_frame",
    "decode_cell",
    "decode_cell_stages",
    "decode_command",
    "decode_consensus_packet",
    "decode_detections",
    "decode_estimate",
    "decode_flood_packet",
    "decode_goal",
    "decode_gps_fix",
    "decode_link_table",
    "decode_mode",
    "decode_packets",
    "decode_ready",
    "decode_reception",
    "decode_step",
    "decode_target_estimate",
    "decode_watch_output",
    "detections_frame_id",
    "encode_cell",
    "encode_cell_stages",
    "encode_clock",
    "encode_command",
    "encode_consensus_packet",
    "encode_detections",
    "encode_estimate",
    "encode_flood_packet",
    "encode_goal",
    "encode_gps_fix",
    "encode_link_table",
    "encode_mode",
    "encode_ready",
    "encode_reception",
    "encode_report",
    "encode_step",
    "encode_step_inputs",
    "encode_summary",
    "encode_target_estimate",
    "nanoseconds_from_stamp",
    "packet_sender",
    "peek_packet",
    "quaternion_from_yaw",
    "seconds_from_stamp",
    "serialize",
    "serialize_consensus_packet",
    "serialize_flood_packet",
    "sim_time_s",
    "stamp_from_seconds",
    "step_from_stamp",
    "yaw_from_quaternion",
    "yaw_variance_unknown",
]
