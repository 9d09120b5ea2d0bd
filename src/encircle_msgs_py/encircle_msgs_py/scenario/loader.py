"""Load a scenario file: read, parse, validate, expand the robot generator, report every problem.

Every failure is a ``ScenarioError`` whose ``problems`` are lines of the form
``<file>: <field path>: <what is wrong>; allowed: <what is allowed>``, for example
``scenarios/default.yaml: robots[2].radius_m: 0.5 is out of range; allowed: 0.2 ≤ value ≤ 0.4``.
No other exception escapes ``load_scenario`` for any file content.

The robot generator draws robots one at a time from ``entity_rng(seed, "generator")``: for
each robot its dynamics, radius, speed ratio and heading, then candidate positions in batches
until one keeps its clearances. Robot k's draws depend only on the robots before it, so the
first n robots of a count-N expansion are exactly the robots of a count-n expansion; this is
what ``with_robot_count`` relies on.
"""

from __future__ import annotations

import json
import math
import types
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
import shapely
import yaml
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo
from shapely.geometry import LineString
from shapely.ops import substring

from .model import RobotSpec, Scenario
from .noise import entity_rng
from .validation import Problem, obstacle_polygons, path_points_m, target_start_m, validate_scenario

PACKAGE = "encircle_msgs_py"
SCENARIO_FOLDER = "scenarios"
CANDIDATE_BATCH = 64
CANDIDATE_BATCHES = 64  # at most 4096 candidate positions per generated robot


class ScenarioError(Exception):
    """A scenario that cannot be used; ``problems`` holds one formatted line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


# --------------------------------------------------------------------------------------------
# Finding and reading the file


def _scenario_folder() -> Any:
    return resources.files(PACKAGE) / SCENARIO_FOLDER


def available_scenarios() -> list[str]:
    """Return the names of the packaged scenarios, sorted."""
    folder = _scenario_folder()
    if not folder.is_dir():
        return []
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def _is_bare_name(text: str) -> bool:
    return "/" not in text and "\\" not in text and not text.endswith(".yaml")


def _read_text(path_or_name: str | Path) -> tuple[str, str]:
    """Return (label, text) of a scenario given by path or packaged name."""
    if not isinstance(path_or_name, Path) and _is_bare_name(str(path_or_name)):
        name = str(path_or_name)
        label = f"{SCENARIO_FOLDER}/{name}.yaml"
        source: Any = _scenario_folder() / f"{name}.yaml"
        if not name or not source.is_file():
            names = ", ".join(available_scenarios()) or "(none)"
            raise ScenarioError([f"{name or repr(name)}: no packaged scenario with this name; allowed: {names}, or a path to a .yaml file"])
    else:
        label = str(path_or_name)
        source = Path(path_or_name)
        if source.is_dir():
            raise ScenarioError([f"{label}: is a directory; allowed: a YAML scenario file"])
    try:
        raw = source.read_bytes()
    except FileNotFoundError:
        raise ScenarioError([f"{label}: file not found"]) from None
    except PermissionError:
        raise ScenarioError([f"{label}: cannot be read (permission denied)"]) from None
    except OSError as exc:
        raise ScenarioError([f"{label}: cannot be read ({exc.strerror or exc})"]) from None
    try:
        return label, raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError([f"{label}: not UTF-8 text (invalid byte at offset {exc.start}); allowed: a UTF-8 YAML file"]) from None


def _one_line(text: object) -> str:
    """Return a message on one line (one problem per line on the command line)."""
    return " ".join(str(text).split())


def _parse_yaml(label: str, text: str) -> Any:
    try:
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        what = " ".join(str(s) for s in (exc.context, exc.problem) if s)
        raise ScenarioError([f"{label}: {where}YAML syntax error: {_one_line(what or exc)}"]) from None
    except yaml.reader.ReaderError as exc:  # a character YAML does not allow (a NUL, say)
        raise ScenarioError([f"{label}: character {exc.position + 1}: YAML syntax error: "
                             f"{_one_line(exc.reason)} (#x{exc.character if isinstance(exc.character, int) else 0:04x}); "
                             "allowed: printable text"]) from None
    except (yaml.YAMLError, ValueError, OverflowError, RecursionError) as exc:
        raise ScenarioError([f"{label}: YAML error: {type(exc).__name__}: {_one_line(exc)}"]) from None
    if data is None:
        raise ScenarioError([f"{label}: the file is empty; allowed: a mapping of scenario keys (at least 'target')"])
    return data


def _deep_merge(base: Any, override: Mapping) -> dict:
    """Return ``base`` with ``override`` merged in: mappings recursively, anything else replaced."""
    merged = dict(base) if isinstance(base, dict) else {}
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        elif isinstance(value, Mapping):
            merged[key] = _deep_merge({}, value)
        else:
            merged[key] = value
    return merged


# --------------------------------------------------------------------------------------------
# Turning pydantic errors into "<path>: <value> ...; allowed: ..." lines


def _show(value: Any, limit: int = 60) -> str:
    """Return a short YAML-like rendering of an offending value."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int) and value.bit_length() > 128:
        return f"an integer of about {int(value.bit_length() * math.log10(2))} digits"
    try:
        text = repr(value) if isinstance(value, (int, float, str)) else json.dumps(value, default=repr)
    except (ValueError, TypeError, RecursionError):
        text = f"a {type(value).__name__}"
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _unwrap(tp: Any) -> tuple[Any, list, bool]:
    """Strip Annotated and Optional from a type; return (type, constraints, nullable)."""
    meta: list = []
    nullable = False
    while True:
        origin = get_origin(tp)
        if origin is Annotated:
            args = get_args(tp)
            tp = args[0]
            for extra in args[1:]:
                meta.extend(extra.metadata if isinstance(extra, FieldInfo) else [extra])
            continue
        if origin in (Union, types.UnionType):
            args = get_args(tp)
            kept = [a for a in args if a is not type(None)]
            nullable = nullable or len(kept) < len(args)
            if len(kept) == 1:
                tp = kept[0]
                continue
        return tp, meta, nullable


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _union_members(tp: Any) -> list[type[BaseModel]]:
    if get_origin(tp) in (Union, types.UnionType):
        return [a for a in get_args(tp) if _is_model(a)]
    return []


def _tags(member: type[BaseModel]) -> tuple:
    kind = member.model_fields.get("kind")
    if kind is None:
        return ()
    return get_args(_unwrap(kind.annotation)[0])


class _Site:
    """What the schema says about one error location."""

    def __init__(self, loc: tuple, root: type[BaseModel] = Scenario) -> None:
        parts: list[str] = []
        tp: Any = root
        meta: list = []
        nullable = False
        for item in loc:
            tp = _unwrap(tp)[0]
            meta = []
            members = _union_members(tp)
            if isinstance(item, int) and get_origin(tp) in (list, tuple):
                args = get_args(tp)
                if get_origin(tp) is list or (len(args) == 2 and args[1] is Ellipsis):
                    tp = args[0]
                else:
                    tp = args[item] if 0 <= item < len(args) else None
                parts.append(f"[{item}]")
            elif isinstance(item, str) and _is_model(tp) and item in tp.model_fields:
                field = tp.model_fields[item]
                tp, meta = field.annotation, list(field.metadata)
                parts.append(("." if parts else "") + item)
            elif isinstance(item, str) and any(item in _tags(m) for m in members):
                tp = next(m for m in members if item in _tags(m))  # a discriminated union's tag
            else:
                parts.append(f"[{item}]" if isinstance(item, int) else ("." if parts else "") + str(item))
                tp = None
        tp, more, nullable = _unwrap(tp)
        self.path = "".join(parts) or "(top level)"
        self.type = tp
        self.meta = meta + more
        self.nullable = nullable


def _bound(value: Any) -> str:
    return str(value) if isinstance(value, int) else f"{value:.6g}"


def _range_text(meta: list, ctx: dict | None = None) -> str:
    """Return the bounds of a constrained number, ``"0.2 ≤ value ≤ 0.4"``, or "" if unbounded."""
    bounds = {k: v for k, v in (ctx or {}).items() if k in ("ge", "gt", "le", "lt")}
    for m in meta:
        for key in ("ge", "gt", "le", "lt"):
            if getattr(m, key, None) is not None:
                bounds[key] = getattr(m, key)
    lower = upper = ""
    if "ge" in bounds:
        lower = f"{_bound(bounds['ge'])} ≤ "
    elif "gt" in bounds:
        lower = f"{_bound(bounds['gt'])} < "
    if "le" in bounds:
        upper = f" ≤ {_bound(bounds['le'])}"
    elif "lt" in bounds:
        upper = f" < {_bound(bounds['lt'])}"
    return f"{lower}value{upper}" if lower or upper else ""


def _describe_site(site: _Site, nullable: bool = False) -> str:
    text = _describe(site.type, nullable and site.nullable)
    bounds = _range_text(site.meta)
    return f"{text}, {bounds}" if bounds and site.type in (int, float) else text


def _describe(tp: Any, nullable: bool = False) -> str:
    """Return what a value of type ``tp`` looks like in a file."""
    text = "a valid value"
    members = _union_members(tp)
    if tp is None:
        pass
    elif _is_model(tp):
        text = f"a mapping with keys {', '.join(tp.model_fields)}"
    elif members:
        tags = ", ".join(repr(t) for m in members for t in _tags(m))
        text = f"a mapping with a kind key, one of {tags}"
    elif get_origin(tp) is Literal:
        text = "one of " + ", ".join(repr(a) for a in get_args(tp))
    elif tp is bool:
        text = "true or false"
    elif tp is int:
        text = "an integer"
    elif tp is float:
        text = "a number"
    elif tp is str:
        text = "a string"
    elif get_origin(tp) is tuple:
        n = len(get_args(tp))
        text = "a list [x, y] of 2 numbers" if n == 2 else f"a list of {n} numbers"
    elif get_origin(tp) is list:
        item, _, _ = _unwrap(get_args(tp)[0])
        text = f"a list, each item {_describe(item)}"
    return text + (" or null" if nullable else "")


def _allowed_keys(site: _Site) -> str:
    if _is_model(site.type):
        return ", ".join(site.type.model_fields)
    return "(none)"


def _pydantic_problem(err: dict, root: type[BaseModel] = Scenario) -> Problem:
    """Return (field path, message) for one pydantic error of a ``root`` model (a Scenario by default)."""
    loc = tuple(err.get("loc", ()))
    kind = err.get("type", "")
    value = err.get("input")
    ctx = err.get("ctx") or {}
    if kind in ("extra_forbidden", "invalid_key"):
        parent = _Site(loc[:-1], root)
        site_path = _Site(loc, root).path if kind == "extra_forbidden" else parent.path
        what = "unknown key" if kind == "extra_forbidden" else f"key {_show(loc[-1] if loc else None)} is not a string"
        return site_path, f"{what}; allowed keys: {_allowed_keys(parent)}"
    site = _Site(loc, root)
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        key = str(ctx.get("discriminator", "kind")).strip("'\"")
        path = f"{site.path}.{key}"
        allowed = ctx.get("expected_tags") or ", ".join(repr(t) for m in _union_members(site.type) for t in _tags(m))
        if kind == "union_tag_not_found":
            return path, f"required; allowed: {allowed}"
        return path, f"{_show(ctx.get('tag'))} is not allowed; allowed: {allowed}"
    if kind == "missing":
        return site.path, f"required; allowed: {_describe_site(site)}"
    if kind == "literal_error":
        return site.path, f"{_show(value)} is not allowed; allowed: {', '.join(repr(a) for a in get_args(site.type)) or ctx.get('expected', '')}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        return site.path, f"{_show(value)} is out of range; allowed: {_range_text(site.meta, ctx)}"
    if kind == "finite_number":
        return site.path, f"{_show(value)} is not allowed; allowed: a finite number"
    if kind in ("too_short", "too_long"):
        n = ctx.get("actual_length")
        if get_origin(site.type) is tuple:
            need = f"exactly {len(get_args(site.type))} items"
        elif kind == "too_short":
            need = f"at least {ctx.get('min_length')} items"
        else:
            need = f"at most {ctx.get('max_length')} items"
        return site.path, f"{_show(value)} has {n} items; allowed: {need} ({_describe(site.type)})"
    if kind == "int_from_float":
        return site.path, f"{_show(value)} is not a whole number; allowed: {_describe_site(site)}"
    if kind.endswith("_type") or kind.endswith("_parsing") or kind in ("model_attributes_type",):
        return site.path, f"{_show(value)} has the wrong type; allowed: {_describe_site(site, nullable=True)}"
    return site.path, f"{_show(value)}: {err.get('msg', 'invalid')}; allowed: {_describe_site(site, nullable=True)}"


def problems_from_validation(label: str, exc: ValidationError, prefix: str = "",
                             root: type[BaseModel] = Scenario) -> list[str]:
    """Return one ``<label>: <field path>: <what is wrong>; allowed: ...`` line per error of a ``root`` model."""
    lines = []
    for err in exc.errors():
        path, message = _pydantic_problem(err, root)
        lines.append(f"{label}: {prefix}{path}: {message}")
    return lines


def _format(label: str, problems: list[Problem]) -> list[str]:
    return [f"{label}: {path}: {message}" for path, message in problems]


# --------------------------------------------------------------------------------------------
# Robot generator


def _generate_robots(sc: Scenario) -> tuple[list[RobotSpec], list[Problem]]:
    """Draw the generator's robots (module docstring); return them, or the problem that stopped it."""
    gen = sc.robot_generator
    assert gen is not None
    rng = entity_rng(sc.seed, "generator")
    lo = np.array(gen.region[:2], dtype=float)
    hi = np.array(gen.region[2:], dtype=float)
    robots_xy = [np.asarray(r.position_m, dtype=float) for r in sc.robots]
    robots_delta = [r.radius_m for r in sc.robots]
    fixed = [ob.position_m for ob in sc.punctual_obstacles] + [tuple(target_start_m(sc.target.path))]
    fixed_xy = np.asarray(fixed, dtype=float).reshape(-1, 2)
    walls = shapely.union_all(obstacle_polygons(sc.extended_obstacles)) if sc.extended_obstacles else None
    clearance = gen.min_spacing_m / 2.0
    path_head = None
    if gen.target_path_clearance_m > 0.0:
        line = LineString(path_points_m(sc.target.path))
        path_head = substring(line, 0.0, min(line.length, sc.target.speed_mps * gen.target_path_lookahead_s))
    made: list[RobotSpec] = []
    for k in range(gen.count):
        unicycle = bool(rng.random() < gen.unicycle_share)
        delta = float(rng.uniform(*gen.radius_range_m))
        ratio = float(rng.uniform(*gen.speed_ratio_range))
        heading = float(rng.uniform(0.0, 2.0 * math.pi))
        position = None
        for _ in range(CANDIDATE_BATCHES):
            cand = rng.uniform(lo, hi, size=(CANDIDATE_BATCH, 2))
            ok = np.ones(CANDIDATE_BATCH, dtype=bool)
            if robots_xy:
                gap = np.linalg.norm(cand[:, None, :] - np.asarray(robots_xy)[None, :, :], axis=-1)
                need = np.maximum(gen.min_spacing_m, delta + np.asarray(robots_delta))
                ok &= (gap >= need[None, :]).all(axis=1)
            gap = np.linalg.norm(cand[:, None, :] - fixed_xy[None, :, :], axis=-1)
            ok &= (gap >= delta + clearance).all(axis=1)
            if walls is not None:
                ok &= shapely.distance(shapely.points(cand), walls) >= delta + clearance
            if path_head is not None:
                ok &= shapely.distance(shapely.points(cand), path_head) >= delta + gen.target_path_clearance_m
            if ok.any():
                position = cand[int(np.argmax(ok))]
                break
        if position is None:
            tries = CANDIDATE_BATCH * CANDIDATE_BATCHES
            return made, [
                (
                    "robot_generator",
                    f"could not place robot {k + 1} of {gen.count} in region {list(gen.region)} after {tries} tries; "
                    f"allowed: a region with room for every robot (min_spacing_m {gen.min_spacing_m:g} apart, "
                    f"radius_m + {clearance:g} m from obstacles and the target's start"
                    + (f", radius_m + target_path_clearance_m {gen.target_path_clearance_m:g} m from the target's "
                       f"first {gen.target_path_lookahead_s:g} s of path" if path_head is not None else "") + ")",
                )
            ]
        robots_xy.append(position)
        robots_delta.append(delta)
        made.append(
            RobotSpec(
                id=gen.first_id + k,
                dynamics="unicycle" if unicycle else "linear",
                position_m=(float(position[0]), float(position[1])),
                heading_rad=heading if unicycle else 0.0,
                radius_m=delta,
                max_speed_mps=ratio * sc.target.speed_mps,
                max_turn_rate_radps=gen.max_turn_rate_radps,
                comm_range_m=gen.comm_range_m,
                camera_range_m=gen.camera_range_m,
            )
        )
    return made, []


def _expand(label: str, sc: Scenario) -> Scenario:
    """Return ``sc`` with its generator's robots appended and ``robot_generator`` set to None."""
    if sc.robot_generator is None:
        return sc
    try:
        with np.errstate(all="ignore"):
            made, problems = _generate_robots(sc)
    except ValidationError as exc:
        raise ScenarioError(problems_from_validation(label, exc, prefix="robot_generator: robots: ")) from None
    except (ValueError, OverflowError) as exc:
        raise ScenarioError([f"{label}: robot_generator: cannot draw robots ({exc}); allowed: a finite region and ranges"]) from None
    if problems:
        raise ScenarioError(_format(label, problems))
    data = sc.model_dump()
    data["robots"] = data["robots"] + [r.model_dump() for r in made]
    data["robot_generator"] = None
    return Scenario.model_validate(data)


# --------------------------------------------------------------------------------------------
# Public API


def _validated(label: str, data: dict) -> Scenario:
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(problems_from_validation(label, exc)) from None
    problems = validate_scenario(scenario)
    if problems:
        raise ScenarioError(_format(label, problems))
    if scenario.robot_generator is not None:
        scenario = _expand(label, scenario)
        problems = validate_scenario(scenario)
        if problems:
            raise ScenarioError(_format(label, problems))
    return scenario


def load_scenario_text(
    text: str, *, source: str = "<text>", seed: int | None = None, overrides: dict | None = None
) -> Scenario:
    """Parse, validate and resolve a scenario given as YAML text; ``source`` labels the messages."""
    return load_scenario_data(_parse_yaml(source, text), source=source, seed=seed, overrides=overrides)


def load_scenario_data(
    data: Any, *, source: str = "<data>", seed: int | None = None, overrides: dict | None = None
) -> Scenario:
    """Validate and resolve a scenario already parsed into plain data (what ``yaml.safe_load`` gives)."""
    if not isinstance(data, dict):
        raise ScenarioError(
            [f"{source}: (top level): {_show(data)} is not a mapping; allowed: a mapping with keys {', '.join(Scenario.model_fields)}"]
        )
    data = dict(data)
    if overrides:
        data = _deep_merge(data, overrides)
    if seed is not None:
        data["seed"] = seed
    return _validated(source, data)


def load_scenario(path_or_name: str | Path, *, seed: int | None = None, overrides: dict | None = None) -> Scenario:
    """Load a scenario by path or packaged name, validated, generator expanded, defaults filled.

    ``seed`` replaces the file's seed before the generator runs; ``overrides`` is a nested dict
    deep-merged into the file's data before validation (``{"consensus": {"rounds": 5}}``).
    Raise ``ScenarioError`` listing every problem.
    """
    label, text = _read_text(path_or_name)
    return load_scenario_text(text, source=label, seed=seed, overrides=overrides)


def resolved_yaml(scenario: Scenario) -> str:
    """Return the whole scenario as YAML, every default filled in; loading it gives an equal Scenario."""
    data = scenario.model_dump(mode="json")
    header = f"# Resolved scenario {scenario.name!r}, seed {scenario.seed}: every default filled in.\n"
    return header + yaml.safe_dump(data, sort_keys=False, allow_unicode=True, default_flow_style=None, width=100)


def with_robot_count(scenario: Scenario, n: int) -> Scenario:
    """Return ``scenario`` with only its first ``n`` robots (for sweeps over the team size).

    For a loaded generator scenario this equals regenerating with ``count = n`` (the draws are
    sequential, module docstring). A scenario that still holds its ``robot_generator`` (built
    without the loader) is expanded with ``count = n`` first. Raise ValueError when ``n`` is
    below 1 or above the number of robots available.
    """
    if n < 1:
        raise ValueError(f"robot count {n} is out of range; allowed: n ≥ 1")
    if scenario.robot_generator is not None:
        gen = scenario.robot_generator.model_copy(update={"count": n})
        scenario = _expand(scenario.name, scenario.model_copy(update={"robot_generator": gen}))
    if not 1 <= n <= len(scenario.robots):
        raise ValueError(f"robot count {n} is out of range; allowed: 1 ≤ n ≤ {len(scenario.robots)}")
    data = scenario.model_dump()
    data["robots"] = data["robots"][:n]
    return Scenario.model_validate(data)
