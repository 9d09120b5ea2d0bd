"""Test session set-up: a private ROS_DOMAIN_ID and localhost-only discovery.

This runs before any test module imports rclpy, so every node the tests create lives on a
domain no other test session (or user) shares, and DDS never leaves loopback.
"""

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
if "ENCIRCLE_TEST_DOMAIN_ID" in os.environ:
    os.environ["ROS_DOMAIN_ID"] = os.environ["ENCIRCLE_TEST_DOMAIN_ID"]
else:
    # Fast DDS accepts domain ids up to 232; derive one from the pid so that parallel
    # sessions on one machine do not meet.
    os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 200)


import pytest  # noqa: E402  (after the environment: rclpy must see it first)


@pytest.fixture(scope="module")
def context():
    """A private rclpy context for one test module's in-process nodes, shut down after it."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    yield ctx
    rclpy.try_shutdown(context=ctx)
