"""``encircle soak``: run a scenario in ROS for M minutes with its target path looped, and watch for leaks.

It starts ``encircle run --mode ros`` (the scenario with ``target.path.loop`` on and no end)
as a child process group and, every ``sample_s`` seconds, prints each process's resident
memory (``/proc/<pid>/status`` VmRSS: the launcher, the world, every robot process), the steps
per second and the message rate, both counted from the run's recording as it grows (it is
flushed every step: ``/world/truth`` once a step; every message the world publishes or receives
on the recorded topics). That rate leaves out what the recording does not hold (the sensor
readings, link table, clock and the robots' consensus packets), which scale with the steps.
After M minutes it stops the run (SIGINT, as Ctrl-C) and judges it: it fails (exit 1) if a
process's RSS grew by more than ``RSS_GROWTH_LIMIT`` between the sample at ``warmup_min``
minutes and the last one, or the step rate (the mean of the first and of the last
``RATE_WINDOW_SAMPLES`` judged samples) fell by more than ``RATE_DROP_LIMIT``.
"""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from encircle_msgs_py import topics

from . import recording_recovery as recovery
from .provenance import provenance

RSS_GROWTH_LIMIT = 0.10
RATE_DROP_LIMIT = 0.10
RATE_WINDOW_SAMPLES = 3
"""The step rate is judged on the mean of up to this many samples at each end of the judged span.

One period's rate swings by ±10 % from the next on an idle machine (the lockstep's pace
follows the scheduling of 2 cores among 7 processes): a single sample at each end would judge that noise.
"""
WARMUP_MIN = 5.0
STOP_TIMEOUT_S = 60.0
LOOP_DURATION_S = 1e7  # "no end": the soak stops the run itself


@dataclass(frozen=True)
class Sample:
    """One look at a running soak."""

    t_s: float  # wall seconds since the run started
    rss_mb: dict[str, float]  # process name → resident memory
    steps_per_s: float
    messages_per_s: float
    steps: int


class MessageTally:
    """Count the messages per topic of an MCAP file that is still being written, reading only what is new."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.offset = len(recovery.MAGIC)
        self._topics: dict[int, str] = {}
        self.counts: Counter[str] = Counter()

    def update(self) -> Counter[str]:
        """Read the whole records written since the last call; return the total counts so far."""
        if not self.path.exists():
            return self.counts
        with self.path.open("rb") as f:
            size = os.fstat(f.fileno()).st_size
            while self.offset + recovery.RECORD_HEADER.size <= size:
                f.seek(self.offset)
                head = f.read(recovery.RECORD_HEADER.size)
                opcode, length = recovery.RECORD_HEADER.unpack(head)
                end = self.offset + len(head) + length
                if opcode not in recovery.KNOWN_OPCODES or end > size or opcode == recovery.FOOTER_OPCODE:
                    break
                self._count(head + f.read(length))
                self.offset = end
        return self.counts

    def _count(self, record: bytes) -> None:
        try:
            for r in StreamReader(io.BytesIO(record), skip_magic=True).records:
                if isinstance(r, Channel):
                    self._topics[r.id] = r.topic
                elif isinstance(r, Message):
                    self.counts[self._topics.get(r.channel_id, "?")] += 1
        except EndOfFile:
            pass  # one record at a time: the stream ends after it
        except McapError:
            pass


def processes(root_pid: int) -> dict[str, int]:
    """Return the launcher (``root_pid``) and its node processes by name: ``launcher``, ``world``, ``robot_<i>``."""
    found = {"launcher": root_pid}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            if int(stat.rsplit(")", 1)[1].split()[1]) != root_pid:
                continue
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if b"encircle_world.world_node" in argv:
            found["world"] = int(entry)
        elif b"encircle_agent.robot_node" in argv:
            # A robot's own process is started on its config file, robot_configs/robot_<i>.yaml.
            ids = [re.search(rb"robot_(\d+)\.yaml$", a) for a in argv if a.startswith(b"config:=")]
            found[f"robot_{ids[0].group(1).decode()}" if ids and ids[0] else "robots"] = int(entry)
    return found


def rss_mb(pid: int) -> float | None:
    """Return a process's resident memory in MB (None if it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def judge(samples: list[Sample], warmup_s: float) -> list[str]:
    """Return why a soak failed (empty: it passed): RSS growth or a step-rate drop after the warm-up."""
    if len(samples) < 2:
        return ["fewer than two samples: run longer than two sample periods"]
    base = next((s for s in samples if s.t_s >= warmup_s), samples[0])
    last = samples[-1]
    if base is last:
        base = samples[-2]
    problems = []
    for name, before in base.rss_mb.items():
        after = last.rss_mb.get(name)
        if after is not None and before > 0 and (after - before) / before > RSS_GROWTH_LIMIT:
            problems.append(f"{name} grew from {before:.1f} to {after:.1f} MB RSS "
                            f"(+{100 * (after - before) / before:.0f} %, limit {100 * RSS_GROWTH_LIMIT:.0f} %)")
    judged = samples[samples.index(base):]
    window = max(1, min(RATE_WINDOW_SAMPLES, len(judged) // 3))
    early = sum(s.steps_per_s for s in judged[:window]) / window
    late = sum(s.steps_per_s for s in judged[-window:]) / window
    if early > 0 and (early - late) / early > RATE_DROP_LIMIT:
        problems.append(f"the step rate fell from {early:.2f} to {late:.2f} steps/s (the mean of the first and "
                        f"of the last {window} judged samples; limit {100 * RATE_DROP_LIMIT:.0f} %)")
    return problems


def format_sample(s: Sample) -> str:
    """Return a sample's line: time, rates and every process's RSS."""
    memory = ", ".join(f"{name} {mb:.1f}" for name, mb in sorted(s.rss_mb.items()))
    return (f"soak {s.t_s / 60:5.2f} min: step {s.steps}, {s.steps_per_s:.2f} steps/s, "
            f"{s.messages_per_s:.0f} recorded messages/s; RSS MB: {memory}")


def _command(minutes: float, sample_s: float, warmup_min: float, scenario: str, robots: int | None) -> str:
    """Return the soak's command line as a user types it (its provenance)."""
    line = f"encircle soak --minutes {minutes:g} --sample-s {sample_s:g} --warmup-minutes {warmup_min:g}"
    line += f" --scenario {scenario}" if scenario != "default" else ""
    return line + (f" --robots {robots}" if robots is not None else "")


def run_soak(minutes: float, sample_s: float = 60.0, warmup_min: float = WARMUP_MIN, scenario: str = "default",
             robots: int | None = None, out: Path | None = None) -> int:
    """Run the soak (module docstring); return 0 if it passed, 1 if it failed, 3 if the run never started."""
    from encircle_msgs_py.scenario import load_scenario, resolved_yaml
    from encircle_world.run_files import default_run_dir

    overrides = {"target": {"path": {"loop": True}}, "end": {"kind": "duration", "duration_s": LOOP_DURATION_S}}
    loaded = load_scenario(scenario, overrides=overrides)
    out = Path(out) if out is not None else default_run_dir(loaded).with_name(
        f"soak-{default_run_dir(loaded).name}")
    with tempfile.TemporaryDirectory(prefix="encircle-soak-") as folder:
        path = Path(folder) / "soak.yaml"
        path.write_text(resolved_yaml(loaded))
        command = [sys.executable, "-m", "encircle_lab.cli", "run", "--mode", "ros", "--quiet",
                   "--scenario", str(path), "--out", str(out)]
        if robots is not None:
            command += ["--robots", str(robots)]
        print(f"soak: {minutes:g} min of {scenario!r} with its target path looped, a sample every "
              f"{sample_s:g} s, judged from minute {warmup_min:g}; run folder {out}", file=sys.stderr)
        started, started_utc = time.time(), time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime())
        launcher = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    start_new_session=True)
        samples = _watch(launcher, out, minutes * 60.0, sample_s)
        _stop(launcher)
    if not samples:
        print("soak: the run never started (no step recorded)", file=sys.stderr)
        return 3
    problems = judge(samples, warmup_min * 60.0)
    # Where and on what code it ran, and how loaded the machine was: a step rate means little without it.
    config = {"minutes": minutes, "sample_s": sample_s, "warmup_min": warmup_min, "scenario": scenario,
              "robots": robots, "load_average_end": list(os.getloadavg())}
    summary = {"samples": [s.__dict__ for s in samples], "problems": problems, "config": config,
               "provenance": provenance(_command(minutes, sample_s, warmup_min, scenario, robots), started_utc, time.time() - started,
                                        {"kind": "local", "jobs": 1}, {"total": 1, "cached": 0}, out)}
    (out / "soak.json").write_text(json.dumps(summary, indent=2) + "\n")
    for p in problems:
        print(f"soak: FAIL: {p}", file=sys.stderr)
    if not problems:
        print(f"soak: passed ({len(samples)} samples; {out / 'soak.json'})", file=sys.stderr)
    return 1 if problems else 0


def _watch(launcher: subprocess.Popen, out: Path, duration_s: float, sample_s: float) -> list[Sample]:
    """Sample every ``sample_s`` s for ``duration_s`` s; rates over whole periods only, from the first step seen."""
    tally = MessageTally(out / "recording" / "recording.mcap")
    started = time.monotonic()
    samples: list[Sample] = []
    last: tuple[float, int, int] | None = None  # t, steps, messages of the previous look
    n = 0
    try:
        while (n + 1) * sample_s <= duration_s + 1e-9 and launcher.poll() is None:
            n += 1
            time.sleep(max(0.0, started + n * sample_s - time.monotonic()))
            now = time.monotonic() - started
            counts = tally.update()
            steps, messages = counts.get(topics.WORLD_TRUTH, 0), sum(counts.values())
            if steps == 0:
                continue  # still starting
            if last is None:
                print(f"soak {now / 60:5.2f} min: step {steps}; rates from the next sample on", flush=True)
            else:
                span = now - last[0]
                samples.append(Sample(now, _memory(launcher.pid), (steps - last[1]) / span,
                                      (messages - last[2]) / span, steps))
                print(format_sample(samples[-1]), flush=True)
            last = (now, steps, messages)
    except KeyboardInterrupt:
        print("soak: interrupted; judging the samples so far", file=sys.stderr)
    return samples


def _memory(root_pid: int) -> dict[str, float]:
    return {name: mb for name, pid in processes(root_pid).items() if (mb := rss_mb(pid)) is not None}


def _stop(launcher: subprocess.Popen) -> None:
    if launcher.poll() is None:
        os.killpg(launcher.pid, signal.SIGINT)  # as Ctrl-C: the launcher stops every node and closes the run
        try:
            launcher.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait(timeout=10)
