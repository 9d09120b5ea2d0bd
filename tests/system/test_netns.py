"""Across hosts: the world in one network namespace, the robots in two others, over DDS.

As root, the test creates four network namespaces of its own: ``world``, ``robotsA`` and
``robotsB``, each joined by a veth pair to a bridge in a fourth (``bridge``) namespace, with private
addresses 10.231.0.1–3/24 that exist only inside them. Multicast is dropped there (no MULTICAST
flag on the veths, an unreachable route for 224.0.0.0/4, no multicast flooding on the bridge), so
the three "hosts" find each other only through ``ROS_STATIC_PEERS``. Each one runs its part
with the launcher (``encircle run --only world`` / ``--only robots --robot-ids ...``), with
Fast DDS on UDP only (network namespaces still share ``/dev/shm``; two real machines would not).
The run must end, its ``metrics.json`` be complete and its trajectories equal the in-process
harness's: the system runs across machines with no code change. Both ends of every veth are
created inside the test's namespaces and all of them are deleted at the end, whatever happens;
the host's own interfaces are never touched. Skipped, with the reason, when not root or
without ``ip netns``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from encircle_lab.harness import run_harness  # noqa: E402
from encircle_msgs_py.scenario import resolved_yaml  # noqa: E402

from tests.support.scenarios import tiny_scenario  # noqa: E402

pytestmark = pytest.mark.ros

SUBNET = "10.231.0"
HOSTS = {"world": 1, "robotsA": 2, "robotsB": 3}  # namespace role → last address byte
RUN_TIMEOUT_S = 180.0
IP_TIMEOUT_S = 10.0


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT_S, check=check)


def _host_links() -> set[str]:
    return {line.split(":")[1].strip().split("@")[0] for line in _ip("-o", "link", "show").stdout.splitlines()}


def _why_not() -> str | None:
    """Return why the test cannot run here, or None."""
    if os.geteuid() != 0:
        return "needs root to create network namespaces (ip netns)"
    if shutil.which("ip") is None:
        return "no 'ip' command (iproute2)"
    probe = f"encprobe{os.getpid()}"
    try:
        made = _ip("netns", "add", probe, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"ip netns is not usable: {exc}"
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


class Namespaces:
    """The test's namespaces: names, addresses, and a teardown that always runs."""

    def __init__(self) -> None:
        tag = os.getpid() % 100000
        self.bridge = f"enc{tag}br"
        self.names = {role: f"enc{tag}{role[0]}{role[-1]}" for role in HOSTS}  # encNNNNwd, encNNNNrA, ...
        self.address = {role: f"{SUBNET}.{k}" for role, k in HOSTS.items()}
        self.veth = {role: (f"e{tag}{role[0]}{role[-1]}0", f"e{tag}{role[0]}{role[-1]}1") for role in HOSTS}
        self.created: list[str] = []

    def _add(self, name: str) -> None:
        _ip("netns", "add", name)
        self.created.append(name)

    def exec(self, ns: str, *args: str) -> subprocess.CompletedProcess:
        return _ip("netns", "exec", ns, *args)

    def create(self) -> None:
        self._add(self.bridge)
        self.exec(self.bridge, "ip", "link", "set", "lo", "up")
        self.exec(self.bridge, "ip", "link", "add", "br0", "type", "bridge")
        self.exec(self.bridge, "ip", "link", "set", "br0", "up")
        for role, ns in self.names.items():
            self._add(ns)
            inner, outer = self.veth[role]
            # Both ends are born inside the test's namespaces: nothing appears on the host.
            _ip("link", "add", inner, "netns", ns, "type", "veth", "peer", "name", outer, "netns", self.bridge)
            self.exec(self.bridge, "ip", "link", "set", outer, "master", "br0", "up")
            self.exec(self.bridge, "bridge", "link", "set", "dev", outer, "mcast_flood", "off")
            self.exec(ns, "ip", "link", "set", "lo", "up")
            self.exec(ns, "ip", "link", "set", inner, "multicast", "off")
            self.exec(ns, "ip", "addr", "add", f"{self.address[role]}/24", "dev", inner)
            self.exec(ns, "ip", "link", "set", inner, "up")
            self.exec(ns, "ip", "route", "add", "unreachable", "224.0.0.0/4")

    def bridge_bytes(self) -> dict[str, int]:
        """Bytes each host sent into the bridge (the bridge port's receive counter)."""
        out = {}
        for role, (_, outer) in self.veth.items():
            stats = self.exec(self.bridge, "cat", f"/sys/class/net/{outer}/statistics/rx_bytes").stdout
            out[role] = int(stats.strip() or 0)
        return out

    def destroy(self) -> None:
        for ns in reversed(self.created):  # deleting a namespace deletes its veth ends too
            _ip("netns", "del", ns, check=False)
        self.created = []


@pytest.fixture
def namespaces():
    reason = _why_not()
    if reason is not None:
        pytest.skip(reason)
    before = _host_links()
    ns = Namespaces()
    try:
        ns.create()
        yield ns
    finally:
        ns.destroy()
        assert _host_links() == before, "the host's interfaces changed"
        left = _ip("netns", "list").stdout
        assert not any(name in left for name in [ns.bridge, *ns.names.values()]), left


def _launch(ns: Namespaces, role: str, scenario_path: Path, out: Path, *part: str) -> subprocess.Popen:
    peers = ";".join(ns.address.values())  # every host, this one included (its processes meet by unicast too)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "FASTDDS_", "FASTRTPS_"))}
    env.update({
        "ROS_DOMAIN_ID": str(1 + (os.getpid() + 37) % 200),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",  # multicast is dropped: only the static peers work
        "ROS_STATIC_PEERS": peers,
        "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",  # no shared memory: the namespaces share /dev/shm
    })
    command = ["ip", "netns", "exec", ns.names[role], sys.executable, "-m", "encircle_lab.cli", "run",
               "--mode", "ros", "--scenario", str(scenario_path), "--out", str(out), "--quiet", *part]
    log = open(out.parent / f"{role}.out", "w")  # noqa: SIM115 — closed with the process
    return subprocess.Popen(command, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, cwd=Path(__file__).resolve().parents[2])


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)  # the launcher stops its nodes
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=5)


@pytest.mark.slow
def test_the_world_and_the_robots_run_in_three_network_namespaces(namespaces, tmp_path):
    scenario = tiny_scenario()
    scenario_path = tmp_path / "tiny.yaml"
    scenario_path.write_text(resolved_yaml(scenario))
    ids = scenario.robot_ids
    outs = {role: tmp_path / role / "run" for role in HOSTS}
    for out in outs.values():
        out.parent.mkdir(parents=True)
    t0 = time.monotonic()
    processes = {
        "robotsA": _launch(namespaces, "robotsA", scenario_path, outs["robotsA"], "--only", "robots",
                           "--robot-ids", ",".join(map(str, ids[:2]))),
        "robotsB": _launch(namespaces, "robotsB", scenario_path, outs["robotsB"], "--only", "robots",
                           "--robot-ids", ",".join(map(str, ids[2:]))),
        "world": _launch(namespaces, "world", scenario_path, outs["world"], "--only", "world"),
    }
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while any(p.poll() is None for p in processes.values()) and time.monotonic() < deadline:
            time.sleep(0.2)
        wall_s = time.monotonic() - t0
        logs = {role: (out.parent / f"{role}.out").read_text() for role, out in outs.items()}
        codes = {role: p.poll() for role, p in processes.items()}
        assert codes == {"robotsA": 0, "robotsB": 0, "world": 0}, (codes, logs)
    finally:
        for p in processes.values():
            _stop(p)
    metrics = json.loads((outs["world"] / "metrics.json").read_text())
    assert metrics["steps"] == 10 and metrics["collisions"] == 0 and not metrics["failed_robots"], metrics
    assert "interrupted" not in metrics and len(metrics["robots"]) == len(ids)
    # No code change, no difference: the same trajectories as the in-process harness.
    harness = run_harness(scenario)
    ros = np.load(outs["world"] / "trajectories.npz")
    np.testing.assert_array_equal(ros["commands"], harness.commands)
    np.testing.assert_allclose(ros["positions_m"], harness.positions_m, rtol=0, atol=1e-9)
    # Every host's traffic went through the bridge.
    sent = namespaces.bridge_bytes()
    assert all(b > 10_000 for b in sent.values()), sent
    print(f"netns run: {wall_s:.1f} s wall, bytes into the bridge {sent}")


_TALKER = """
import sys, time, rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node(sys.argv[1])
if sys.argv[1] == "talker":
    pub = node.create_publisher(String, "/netns_probe", 10)
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        pub.publish(String(data="hello"))
        rclpy.spin_once(node, timeout_sec=0.1)
else:
    heard = []
    node.create_subscription(String, "/netns_probe", heard.append, 10)
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end and not heard:
        rclpy.spin_once(node, timeout_sec=0.1)
    print("heard" if heard else "silence")
"""


def _probe(ns: Namespaces, peers: str | None, seconds: float = 6.0) -> str:
    """Run a talker in ``world`` and a listener in ``robotsA``; return what the listener heard."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "FASTDDS_", "FASTRTPS_"))}
    env.update({"ROS_DOMAIN_ID": str(1 + (os.getpid() + 61) % 200), "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
                "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"})
    if peers is not None:
        env["ROS_STATIC_PEERS"] = peers
    run = ["ip", "netns", "exec"]
    talker = subprocess.Popen([*run, ns.names["world"], sys.executable, "-c", _TALKER, "talker", str(seconds + 2)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        listener = subprocess.run([*run, ns.names["robotsA"], sys.executable, "-c", _TALKER, "listener", str(seconds)],
                                  env=env, capture_output=True, text=True, timeout=seconds + 30)
    finally:
        _stop(talker)
    return listener.stdout.strip()


@pytest.mark.slow
def test_without_static_peers_the_namespaces_do_not_find_each_other(namespaces):
    """The control: multicast really is dropped, so the run above found its peers by unicast only."""
    assert _probe(namespaces, None) == "silence"
    assert _probe(namespaces, ";".join(namespaces.address.values())) == "heard"


def test_the_reason_to_skip_is_given_when_not_root_or_without_ip(monkeypatch):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert "root" in _why_not()
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert "iproute2" in _why_not()
