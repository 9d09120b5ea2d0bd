"""Dropped messages are counted per topic and warned about at most once per period each."""

from __future__ import annotations

from encircle_msgs_py.rejections import RejectionLog


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def make_log(period_s: float = 5.0):
    clock, lines = FakeClock(), []
    return RejectionLog(lines.append, period_s, clock), clock, lines


def test_the_first_drop_of_a_topic_warns_at_once_with_its_reason():
    log, _, lines = make_log()
    log.drop("gps", "GpsFix: position.x is not finite (nan)")
    assert lines == ["dropped a message (gps): GpsFix: position.x is not finite (nan)"]
    assert log.total["gps"] == 1 and log.warnings["gps"] == 1


def test_a_flood_within_the_period_is_counted_not_logged():
    log, clock, lines = make_log()
    for k in range(1000):
        clock.now_s += 0.001
        log.drop("gps", f"reason {k}")
    assert len(lines) == 1
    assert log.total["gps"] == 1000


def test_after_the_period_one_warning_reports_how_many_were_dropped_and_the_latest_reason():
    log, clock, lines = make_log(period_s=5.0)
    log.drop("gps", "first")
    for k in range(9):
        clock.now_s += 0.5
        log.drop("gps", f"reason {k}")  # 4.5 s after the first warning: still quiet
    assert len(lines) == 1
    clock.now_s += 0.5
    log.drop("gps", "the latest")
    assert lines[-1] == "dropped 10 messages (gps) in the last 5.0 s; the latest: the latest"
    clock.now_s += 5.0
    log.drop("gps", "again")
    assert lines[-1] == "dropped 1 message (gps) in the last 5.0 s; the latest: again"
    assert log.total["gps"] == 12 and log.warnings["gps"] == 3


def test_one_topic_flood_never_silences_another_topic():
    log, clock, lines = make_log()
    for _ in range(100):
        log.drop("consensus", "ConsensusPacket: labels")
    clock.now_s += 0.1
    log.drop("cmd_vel of robot 2", "Command: linear.x is not finite (inf)")
    assert lines == ["dropped a message (consensus): ConsensusPacket: labels",
                     "dropped a message (cmd_vel of robot 2): Command: linear.x is not finite (inf)"]
    assert dict(log.warnings) == {"consensus": 1, "cmd_vel of robot 2": 1}
