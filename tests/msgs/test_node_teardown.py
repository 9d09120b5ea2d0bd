"""A node process whose teardown hangs still ends, with the run's exit code and its stacks in the log."""

import subprocess
import sys
import textwrap
import time

import pytest

pytest.importorskip("rclpy")

HUNG = textwrap.dedent("""
    import time
    from encircle_msgs_py.node_runtime import _within

    def stuck_inside_the_middleware():
        time.sleep(30.0)  # a C call that never returns (the GIL released, as rclpy's waits do)

    with _within("node teardown", 0.5, lambda: {code}):
        stuck_inside_the_middleware()
""")


@pytest.mark.parametrize("code", [0, 3])
def test_a_hung_teardown_exits_with_the_runs_code_and_dumps_the_stacks(code):
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-c", HUNG.format(code=code)], capture_output=True, text=True,
                          timeout=20.0)
    assert time.monotonic() - start < 10.0
    assert done.returncode == code, done.stderr
    assert f"node teardown took over 0.5 s; the threads' stacks follow, then the process exits with {code}" \
        in done.stderr
    assert "stuck_inside_the_middleware" in done.stderr  # the main thread's stack, where it hung


def test_a_teardown_that_ends_in_time_is_left_alone():
    script = ("from encircle_msgs_py.node_runtime import _within\n"
              "with _within('node teardown', 0.5, lambda: 5):\n    pass\n"
              "import time; time.sleep(1.0)\nprint('done')\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=20.0)
    assert done.returncode == 0 and done.stdout.strip() == "done" and "teardown took" not in done.stderr


def test_sigterm_writes_a_node_processs_stacks_to_its_log():
    # The launcher's SIGTERM comes after a SIGINT went unanswered: a process stuck somewhere.
    # Its log then says where, and the signal still stops it.
    script = textwrap.dedent("""
        import sys, time
        from encircle_msgs_py.node_runtime import run_nodes

        def making_the_nodes_forever():
            print("up", flush=True)
            time.sleep(60.0)
            return []

        sys.exit(run_nodes([], making_the_nodes_forever, "test_node", ()))
    """)
    import signal
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    try:
        assert process.stdout.readline().strip() == "up"
        process.send_signal(signal.SIGINT)
        time.sleep(0.3)
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=20.0)
    finally:
        process.kill()
    assert "making_the_nodes_forever" in stderr and "Current thread" in stderr, stderr
    assert process.returncode == 0  # the second signal: an interrupt, and a clean teardown


def test_a_robot_process_that_does_not_stop_after_a_signal_exits_by_itself():
    # The main thread never looks at the stop flag again (as one stuck inside a C call would not):
    # the watchdog, woken by the C-level handler through the wakeup fd, ends the process.
    script = textwrap.dedent("""
        import sys, time
        from encircle_msgs_py.node_runtime import StopRequest

        def stuck_after_the_signal():
            while True:
                time.sleep(0.05)

        StopRequest().install(exit_after_s=0.5)
        print("up", flush=True)
        stuck_after_the_signal()
    """)
    import signal
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    try:
        assert process.stdout.readline().strip() == "up"
        started = time.monotonic()
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=20.0)
    finally:
        process.kill()
    assert process.returncode == 0, stderr
    assert 0.4 < time.monotonic() - started < 10.0
    assert "exit after a stop signal took over 0.5 s" in stderr and "stuck_after_the_signal" in stderr


def test_run_nodes_puts_its_teardown_under_the_deadline():
    # The real wiring: a node whose destruction never returns still ends the process, with the
    # run's exit code, TEARDOWN_TIMEOUT_S after the spin loop ended.
    script = textwrap.dedent("""
        import sys, time
        from rclpy.node import Node
        from encircle_msgs_py.node_runtime import run_nodes

        class Done(Node):
            finished = True
            exit_code = 3

            def destroy_node(self):
                time.sleep(60.0)  # stuck in the middleware

        sys.exit(run_nodes([], lambda: [Done("teardown_test")], "test_node", ()))
    """)
    from encircle_msgs_py.node_runtime import TEARDOWN_TIMEOUT_S

    start = time.monotonic()
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60.0)
    assert done.returncode == 3, done.stderr
    assert TEARDOWN_TIMEOUT_S <= time.monotonic() - start < TEARDOWN_TIMEOUT_S + 20.0
    assert "node teardown took over 5 s" in done.stderr and "destroy_node" in done.stderr
