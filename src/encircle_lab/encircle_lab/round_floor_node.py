"""The raw rclpy round barrier: the floor under the consensus rounds' messaging, for ``encircle bench``.

N nodes (in one process or spread over several) share one topic with the consensus QoS; each
round every node publishes one Float64MultiArray of the consensus packet's size, labelled with
its sender and round, and starts the next round once it holds that round's packet of every
other node (a complete graph). No decoding, no algorithm: what is left is rclpy, the executor
and DDS, so R rounds over this barrier are about the least time R consensus rounds can take
on the same machine and process layout. ``plain``: typed messages, as plain rclpy code would;
``--raw``: serialised bytes both ways (``publish(bytes)``, ``raw=True``), as the robot nodes do.

Run (hosting nodes 1..3 of a team of 15, results to a JSON file)::

    python -m encircle_lab.round_floor_node --team 15 --ids 1,2,3 --rounds 200 --doubles 127 --out f.json
"""

from __future__ import annotations

import argparse
import array
import json
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from encircle_msgs_py.cdr import pack_multiarray
from encircle_msgs_py.node_runtime import SPIN_SLICE_S, make_executor, spin_until
from encircle_msgs_py.step_profile import cpu_s, peak_memory_mb
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from encircle_msgs_py import qos

TOPIC = "/bench/round_floor"
MATCH_TIMEOUT_S = 60.0


def floor_qos(team: int, rounds: int) -> QoSProfile:
    """Return the consensus profile, deep enough for a whole burst like ``consensus_qos``."""
    profile = qos.CONSENSUS(team)
    profile.depth = max(profile.depth, team * (rounds + 2))
    return profile


class BarrierNode(Node):
    """One participant of the barrier."""

    def __init__(self, node_id: int, team: int, doubles: int, depth_rounds: int, raw: bool = False,
                 stop_after: int | None = None, **kwargs) -> None:
        super().__init__(f"round_floor_{node_id}", start_parameter_services=False, enable_rosout=False, **kwargs)
        self.node_id = node_id
        self.team = team
        self.round = 0
        self.stop_after = depth_rounds if stop_after is None else stop_after  # rounds to run, then stay quiet
        self.heard: dict[int, set[int]] = {}
        self.round_end_s: list[float] = []
        self.round_end_cpu_s: list[float] = []
        profile = floor_qos(team, depth_rounds)
        self._pub = self.create_publisher(Float64MultiArray, TOPIC, profile)
        self.raw = raw
        self._sub = self.create_subscription(Float64MultiArray, TOPIC,
                                             self._on_raw if raw else self._on_message, profile, raw=raw)
        self._payload = array.array("d", [0.5] * doubles)
        self._values = np.full(doubles, 0.5)
        self.started = False

    def matched(self) -> bool:
        return self._pub.get_subscription_count() >= self.team and self._sub.get_publisher_count() >= self.team

    def _message(self) -> Float64MultiArray | bytes:
        if self.raw:
            return pack_multiarray(("sender", "round"), (self.node_id, self.round), (0, 0), self._values)
        dims = [MultiArrayDimension(label="sender", size=self.node_id, stride=0),
                MultiArrayDimension(label="round", size=self.round, stride=0)]
        msg = Float64MultiArray(layout=MultiArrayLayout(dim=dims, data_offset=0))
        msg.data = self._payload
        return msg

    def start(self) -> None:
        self.started = True
        self._pub.publish(self._message())
        self._maybe_advance()

    def _on_message(self, msg: Float64MultiArray) -> None:
        dims = msg.layout.dim
        self._heard(dims[0].size, dims[1].size)

    def _on_raw(self, raw: bytes) -> None:
        # CDR: the sizes of dimensions "sender" and "round" sit at fixed offsets (cdr.py).
        self._heard(int.from_bytes(raw[20:24], "little"), int.from_bytes(raw[40:44], "little"))

    def _heard(self, sender: int, rnd: int) -> None:
        if sender == self.node_id:
            return
        self.heard.setdefault(rnd, set()).add(sender)
        if self.started:
            self._maybe_advance()

    def _maybe_advance(self) -> None:
        while self.round < self.stop_after and len(self.heard.get(self.round, ())) >= self.team - 1:
            self.heard.pop(self.round, None)
            self.round_end_s.append(time.perf_counter())
            self.round_end_cpu_s.append(cpu_s())
            self.round += 1
            if self.round < self.stop_after:
                self._pub.publish(self._message())


def run_barrier(ids: list[int], team: int, rounds: int, warmup: int, doubles: int, raw: bool = False) -> dict:
    """Host ``ids`` of a team of ``team`` nodes; run warmup + rounds; return per-node rounds/s."""
    rclpy.init(args=None)
    nodes = [BarrierNode(i, team, doubles, warmup + rounds, raw) for i in ids]
    executor = make_executor()
    try:
        for n in nodes:
            executor.add_node(n)
        if not spin_until(executor, lambda: all(n.matched() for n in nodes), MATCH_TIMEOUT_S):
            raise RuntimeError("the barrier nodes never matched")
        for n in nodes:
            n.start()
        total = warmup + rounds
        finished = spin_until(executor, lambda: all(n.round >= total for n in nodes), 600.0, slice_s=SPIN_SLICE_S)
        # Keep spinning briefly so the last round's packets reach the others.
        spin_until(executor, lambda: False, 1.0)
        result = {}
        cpus = nodes[0].round_end_cpu_s
        cpu_per_round = ((cpus[total - 1] - cpus[warmup - 1]) / rounds
                         if warmup > 0 and len(cpus) >= total else float("nan"))
        for n in nodes:
            ends = n.round_end_s
            if len(ends) > warmup + 1:
                span = ends[min(total, len(ends)) - 1] - ends[warmup - 1] if warmup > 0 else ends[-1] - ends[0]
                done = min(total, len(ends)) - max(warmup, 1)
                result[str(n.node_id)] = done / span if span > 0 else float("nan")
        return {"rounds_per_s": result, "finished": finished, "peak_memory_mb": peak_memory_mb(),
                "process_cpu_s_per_round": cpu_per_round}
    finally:
        executor.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="round_floor", description=__doc__.splitlines()[0])
    parser.add_argument("--team", type=int, required=True, help="nodes in the whole barrier")
    parser.add_argument("--ids", required=True, help="comma-separated node ids hosted here (1..team)")
    parser.add_argument("--rounds", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--doubles", type=int, required=True, help="payload doubles per packet")
    parser.add_argument("--raw", action="store_true", help="serialised bytes both ways, as the robot nodes")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    ids = [int(x) for x in args.ids.split(",") if x]
    result = run_barrier(ids, args.team, args.rounds, args.warmup, args.doubles, args.raw)
    args.out.write_text(json.dumps(result))
    return 0 if result["finished"] else 1


if __name__ == "__main__":
    sys.exit(main())
