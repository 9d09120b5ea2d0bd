"""Dropped messages: count them per topic and warn about them at most once per period each.

A node drops every message its codec rejects (``codecs.Rejection``) and goes on. A flood of
garbage on one topic must neither fill the log nor hide a problem on another topic, so the
warnings are throttled per topic (rclpy's ``throttle_duration_sec`` throttles per call site,
which would let one topic's garbage silence every other's) and each one says how many
messages were dropped since the last. Pure Python: the node passes its logger's ``warning``.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

WARN_PERIOD_S = 5.0


class RejectionLog:
    """Count dropped messages per topic; warn at once for the first, then once per ``period_s``.

    ``drop(what, reason)`` records one dropped message of kind ``what`` (a topic or a short
    name such as ``"gps"``). The first drop of a kind warns at once; later drops within
    ``period_s`` of that warning are only counted, and the first drop after it warns with the
    number dropped since the last warning and the latest reason. ``total`` holds every count.
    """

    def __init__(self, warn: Callable[[str], object], period_s: float = WARN_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._warn = warn
        self.period_s = float(period_s)
        self._clock = clock
        self.total: Counter[str] = Counter()
        self.warnings: Counter[str] = Counter()  # warnings written, per kind
        self._unreported: Counter[str] = Counter()
        self._last_warned_s: dict[str, float] = {}

    def drop(self, what: str, reason: str) -> None:
        """Record one dropped message of kind ``what`` and warn if this kind's period has passed."""
        self.total[what] += 1
        self._unreported[what] += 1
        now = self._clock()
        last = self._last_warned_s.get(what)
        if last is not None and now - last < self.period_s:
            return
        count = self._unreported.pop(what)
        self._last_warned_s[what] = now
        self.warnings[what] += 1
        if last is None:
            self._warn(f"dropped a message ({what}): {reason}")
        else:
            self._warn(f"dropped {count} message{'s' if count != 1 else ''} ({what}) in the last "
                       f"{now - last:.1f} s; the latest: {reason}")
