"""Named QoS profiles of the encircle topics, each chosen on purpose.

| profile | topics |
|---|---|
| ``SENSOR`` | ``/clock``, ``/robot_<i>/gps``, ``/robot_<i>/detections``, ``/robot_<i>/radio_reception``, ``/radio/links`` |
| ``CONSENSUS(n_robots)`` | ``/radio/consensus`` |
| ``COMMAND`` | ``/robot_<i>/cmd_vel`` |
| ``STEP`` | ``/world/step`` |
| ``READY(n_robots)`` | ``/robots/ready`` |
| ``WATCH`` | ``/robot_<i>/estimate``, ``target_estimate``, ``goal``, ``cell``, ``mode``, ``/world/truth``, ``/world/metrics`` (per step) |
| ``LATCHED`` | ``/world/markers`` (static markers), the final metrics summary |
| ``TF`` | ``/tf`` (map → ``robot_<i>/base_link``) |

Every profile is reliable: the system runs in lockstep, so a lost sample is not "stale data
replaced by the next one" but a robot waiting for an input until its timeout and being
declared failed. Best effort (``qos_profile_sensor_data``) suits a free-running stream where
only the newest sample matters; here every sample of every step counts, and even on loopback
best-effort DDS drops samples under load (large fragmented messages, the consensus burst).

A reliable keep-last writer still overwrites samples a slow reader has not acknowledged once
its history is full, and a keyless topic with several writers shares one history on the
reader; so the depth of a shared topic is sized for a whole round of every sender
(docs/architecture.md, QoS note).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _reliable(depth: int, durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=durability,
    )


# World → robot inputs, one writer per topic and one sample per step: the world publishes step
# k+1 only after every command of step k, so at most two samples are ever outstanding.
SENSOR = _reliable(2)

# Robot → world commands and the world's step announcement: one writer, one sample per step;
# depth 10 absorbs a reader that falls a few steps behind.
COMMAND = _reliable(10)
STEP = _reliable(10)

# What robots publish for anyone to watch (RViz, the recorder, ``encircle topic echo``).
WATCH = _reliable(10)

# /tf as tf2_ros's TransformBroadcaster offers it (reliable, volatile, depth 100), so RViz and
# tf2 listeners match it as they match any robot's.
TF = _reliable(100)

# Static markers and the final summary: a late subscriber (RViz, the recorder) still gets them.
LATCHED = _reliable(1, DurabilityPolicy.TRANSIENT_LOCAL)

# A reader of a latched order (the robots' ``/robots/shutdown``): its history is shared by every
# writer of the topic, so a burst of other samples (garbage) must not push the world's out
# before it is taken. Depth takes no part in matching: it pairs with LATCHED writers.
LATCHED_ORDER = _reliable(16, DurabilityPolicy.TRANSIENT_LOCAL)


def consensus_depth(n_robots: int) -> int:
    """Return the history depth of ``/radio/consensus``: four rounds of every sender plus 16."""
    if n_robots < 1:
        raise ValueError(f"n_robots must be ≥ 1, got {n_robots}")
    # N senders per round (own packets included), robots up to a few rounds apart.
    return 4 * int(n_robots) + 16


def CONSENSUS(n_robots: int) -> QoSProfile:  # noqa: N802 — a profile, named like the constants
    """Return the profile of ``/radio/consensus``: reliable, volatile, sized for N senders."""
    return _reliable(consensus_depth(n_robots))


def READY(n_robots: int) -> QoSProfile:  # noqa: N802 — a profile, named like the constants
    """Return the profile of ``/robots/ready``: reliable and transient-local.

    Transient-local so that a world started after its robots still hears every announcement;
    the depth holds one announcement of every robot, since the reader's history is shared.
    """
    if n_robots < 1:
        raise ValueError(f"n_robots must be ≥ 1, got {n_robots}")
    return _reliable(int(n_robots) + 4, DurabilityPolicy.TRANSIENT_LOCAL)
