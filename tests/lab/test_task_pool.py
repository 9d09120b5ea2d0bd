"""The local process pool: its workers go when the process that started them goes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

PARENT = textwrap.dedent("""
    import os, sys, time
    from encircle_lab.task_pool import LocalPool

    def sleep_long(_):
        print(os.getpid(), flush=True)  # the worker's pid, for the test to watch
        time.sleep(120)
        return {}

    if __name__ == "__main__":
        for outcome in LocalPool(2).imap(sleep_long, [0, 1]):
            pass
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is gone for our purpose.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.slow
def test_the_workers_leave_when_the_experiment_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        workers = [int(proc.stdout.readline()) for _ in range(2)]
        assert all(_alive(w) for w in workers)
        proc.send_signal(signal.SIGTERM)  # not Ctrl-C: the workers get nothing themselves
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10.0
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers)
    finally:
        proc.kill()
