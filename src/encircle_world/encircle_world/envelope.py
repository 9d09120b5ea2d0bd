"""The design envelope: does the truth stay within the bounds the robots were designed for?

The robots plan with the user's design bounds (``scenario.design``), never with the truth's
speeds. The world, which knows the truth, checks them: a target faster than
``assumed_target_max_speed_mps`` or a moving point obstacle faster than
``assumed_obstacle_max_speed_mps`` puts the run outside the envelope, where the cell's
one-step compensation and the mover avoidance no longer cover what moves. Such a run is
reported (``metrics.json`` ``design_envelope``, the run's printed summary), never hidden.
"""

from __future__ import annotations

from encircle_msgs_py.scenario.model import Scenario


def design_envelope(scenario: Scenario) -> dict:
    """Return ``{"inside": bool, "violations": [...]}``: each truth speed above its design bound.

    A violation: ``{"kind": "target" | "punctual_obstacle", "id": 0 or the obstacle id,
    "true_speed_mps", "assumed_max_speed_mps"}``. Static obstacles never violate.
    """
    design = scenario.design
    violations = []
    if scenario.target.speed_mps > design.assumed_target_max_speed_mps:
        violations.append({"kind": "target", "id": 0, "true_speed_mps": float(scenario.target.speed_mps),
                           "assumed_max_speed_mps": float(design.assumed_target_max_speed_mps)})
    for o in scenario.punctual_obstacles:
        if o.motion != "static" and o.speed_mps > design.assumed_obstacle_max_speed_mps:
            violations.append({"kind": "punctual_obstacle", "id": int(o.id), "true_speed_mps": float(o.speed_mps),
                               "assumed_max_speed_mps": float(design.assumed_obstacle_max_speed_mps)})
    return {"inside": not violations, "violations": violations}


def envelope_warning(envelope: dict) -> str:
    """Return a one-line warning for a run outside the envelope ('' inside it)."""
    if envelope.get("inside", True):
        return ""
    parts = []
    for v in envelope.get("violations", []):
        what = "the target" if v["kind"] == "target" else f"point obstacle {v['id']}"
        parts.append(f"{what} moves at {v['true_speed_mps']:.3f} m/s > the assumed {v['assumed_max_speed_mps']:.3f} m/s")
    return ("OUTSIDE the design envelope: " + "; ".join(parts)
            + " (scenario design: bounds; the robots' safety margins do not cover this)")
