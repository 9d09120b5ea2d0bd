"""The tiny scenario the system tests run: the default scenario, three robots, three rounds, a second."""

from __future__ import annotations

from encircle_msgs_py.scenario import Scenario, load_scenario
from encircle_msgs_py.scenario.loader import with_robot_count

# Three consensus rounds and no warm-up keep a step short; one second is ten steps.
TINY = {"consensus": {"rounds": 3, "warmup_rounds": 0}, "end": {"kind": "duration", "duration_s": 1.0}}


def tiny_scenario(duration_s: float = 1.0, *, n_robots: int | None = 3, **overrides) -> Scenario:
    """Return the default scenario cut to ``n_robots`` robots (None: all) running ``duration_s``.

    ``overrides`` replace whole top-level sections of ``TINY`` (``consensus={"method": "flooding"}``
    also drops its three rounds), as the scenario loader's overrides do.
    """
    sections = {**TINY, "end": {"kind": "duration", "duration_s": duration_s}, **overrides}
    scenario = load_scenario("default", overrides=sections)
    return scenario if n_robots is None else with_robot_count(scenario, n_robots)
