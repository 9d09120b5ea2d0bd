"""Test session set-up: a private ROS_DOMAIN_ID and localhost-only discovery.

This runs before any test module imports rclpy, so every node the tests create lives on a
domain no other test session (or user) shares, and DDS never leaves loopback.
"""

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
if "ENCIRCLE_TEST_DOMAIN_ID" in os.environ:
    # Parallel workers (pytest-xdist's gw0, gw1, ...) each take the next domain up.
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw")
    os.environ["ROS_DOMAIN_ID"] = str(int(os.environ["ENCIRCLE_TEST_DOMAIN_ID"]) + (int(worker) if worker.isdigit() else 0))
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
