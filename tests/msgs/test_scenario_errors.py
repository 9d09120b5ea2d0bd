"""Bad scenario files: every problem names the file, the field path and what is allowed."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml
from encircle_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from encircle_msgs_py.scenario.cli import main
from encircle_msgs_py.scenario.loader import load_scenario_data, load_scenario_text
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

VALID = {
    "name": "small",
    "seed": 3,
    "robots": [
        {"id": 1, "position_m": [0.0, 0.0]},
        {"id": 2, "dynamics": "unicycle", "position_m": [3.0, 0.0], "heading_rad": 1.0},
    ],
    "robot_generator": {"count": 3, "region": [-20.0, -20.0, -10.0, -10.0], "first_id": 10},
    "target": {"path": {"kind": "waypoints", "waypoints_m": [[0.0, 6.0], [30.0, 6.0]]}},
    "punctual_obstacles": [
        {"id": 1, "position_m": [10.0, -10.0]},
        {"id": 2, "position_m": [-5.0, 20.0], "motion": "path", "waypoints_m": [[-5.0, 20.0], [5.0, 20.0]]},
    ],
    "extended_obstacles": [{"id": 3, "name": "box", "polygon_m": [[20.0, 20.0], [25.0, 20.0], [25.0, 25.0], [20.0, 25.0]]}],
}


def _problems(tmp_path, data_or_text) -> tuple[str, list[str]]:
    """Write a scenario file, load it, return (file label, problems); fail if it loads."""
    path = tmp_path / "bad.yaml"
    text = data_or_text if isinstance(data_or_text, str) else yaml.safe_dump(data_or_text, sort_keys=False)
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.problems, "a ScenarioError must list at least one problem"
    return str(path), info.value.problems


def _valid() -> dict:
    return copy.deepcopy(VALID)


def test_the_base_scenario_is_valid():
    sc = load_scenario_data(_valid())
    assert [r.id for r in sc.robots] == [1, 2, 10, 11, 12]


def test_unknown_top_level_key_lists_the_allowed_keys(tmp_path):
    data = _valid()
    data["robotz"] = []
    label, problems = _problems(tmp_path, data)
    assert problems == [f"{label}: robotz: unknown key; allowed keys: " + ", ".join(Scenario.model_fields)]


def test_unknown_nested_key_names_its_path_and_the_allowed_keys(tmp_path):
    data = _valid()
    data["robots"][1]["radius"] = 0.3
    data["target"]["path"]["speed"] = 3.0
    label, problems = _problems(tmp_path, data)
    assert problems[0].startswith(f"{label}: robots[1].radius: unknown key; allowed keys: id, dynamics, position_m,")
    assert "radius_m" in problems[0]
    assert problems[1].startswith(f"{label}: target.path.speed: unknown key; allowed keys: kind, waypoints_m, loop")


def test_wrong_type_says_what_type_is_allowed(tmp_path):
    data = _valid()
    data["robots"][0]["position_m"] = "here"
    data["dt_s"] = "fast"
    label, problems = _problems(tmp_path, data)
    assert f"{label}: dt_s: 'fast' has the wrong type; allowed: a number, 0 < value" in problems
    assert f"{label}: robots[0].position_m: 'here' has the wrong type; allowed: a list [x, y] of 2 numbers" in problems


def test_out_of_range_radius_gives_the_bounds(tmp_path):
    data = _valid()
    data["robots"][1]["radius_m"] = 0.5
    label, problems = _problems(tmp_path, data)
    assert problems == [f"{label}: robots[1].radius_m: 0.5 is out of range; allowed: 0.2 ≤ value ≤ 0.4"]


def test_out_of_range_speed_ratio_gives_the_speed_bounds(tmp_path):
    data = _valid()
    data["target"]["speed_mps"] = 4.0
    data["robots"][0]["max_speed_mps"] = 10.5  # ratio 2.625 > 2.5
    data["robots"][1]["max_speed_mps"] = 8.0
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: robots[0].max_speed_mps: 10.5 is out of range; allowed: 4 ≤ value ≤ 10 "
        "(1 ≤ v_max / v_target ≤ 2.5 with v_target = 4, eq. 7)"
    ]


def test_speed_ratio_accepts_the_exact_bounds():
    data = _valid()
    data["target"]["speed_mps"] = 4.0
    data["robots"][0]["max_speed_mps"] = 10.0
    data["robots"][1]["max_speed_mps"] = 4.0
    data["robot_generator"]["speed_ratio_range"] = [1.0, 1.0]
    assert load_scenario_data(data).robots[0].max_speed_mps == 10.0


def test_bad_literal_lists_the_allowed_values(tmp_path):
    data = _valid()
    data["robots"][0]["dynamics"] = "omni"
    data["noise"] = {"convention": "matlab"}
    label, problems = _problems(tmp_path, data)
    assert f"{label}: noise.convention: 'matlab' is not allowed; allowed: 'paper', 'reference'" in problems
    assert f"{label}: robots[0].dynamics: 'omni' is not allowed; allowed: 'linear', 'unicycle'" in problems


def test_bad_path_kind_lists_the_path_kinds(tmp_path):
    data = _valid()
    data["target"]["path"]["kind"] = "spiral"
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: target.path.kind: 'spiral' is not allowed; allowed: 'waypoints', 'circle', 'figure_eight', 'line'"
    ]


def test_self_intersecting_polygon_names_the_polygon_index(tmp_path):
    data = _valid()
    bowtie = {"id": 4, "polygon_m": [[30.0, 30.0], [35.0, 35.0], [35.0, 30.0], [30.0, 35.0]]}
    data["extended_obstacles"].append(bowtie)
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: extended_obstacles[1].polygon_m: the polygon's edges cross or touch (self-intersecting); "
        "allowed: a simple polygon with non-zero area"
    ]


def test_zero_area_polygon_is_rejected(tmp_path):
    data = _valid()
    data["extended_obstacles"][0]["polygon_m"] = [[30.0, 30.0], [31.0, 31.0], [32.0, 32.0]]
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: extended_obstacles[0].polygon_m: the polygon has zero area (its vertices are collinear or repeated); "
        "allowed: a simple polygon with non-zero area"
    ]


def test_robot_inside_or_touching_an_extended_obstacle_is_rejected(tmp_path):
    data = _valid()
    data["robots"][0]["position_m"] = [22.0, 22.0]
    data["robots"][1]["position_m"] = [25.1, 22.0]  # 0.1 m from the box, radius 0.3
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: robots[0].position_m: [22, 22] is inside extended_obstacles[0] ('box'); "
        "allowed: at least radius_m (0.3 m) outside every extended obstacle",
        f"{label}: robots[1].position_m: [25.1, 22] is 0.1 m from extended_obstacles[0] ('box'); "
        "allowed: at least radius_m (0.3 m) outside every extended obstacle",
    ]


def test_overlapping_robots_are_rejected(tmp_path):
    data = _valid()
    data["robots"][1]["position_m"] = [0.5, 0.0]
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: robots[1].position_m: [0.5, 0] overlaps robots[0] (centres 0.5 m apart); "
        "allowed: centres at least radius_m + radius_m = 0.6 m apart"
    ]


def test_robot_on_a_point_obstacle_or_the_targets_start_is_rejected(tmp_path):
    data = _valid()
    data["robots"][0]["position_m"] = [10.0, -10.1]
    data["robots"][1]["position_m"] = [0.0, 6.0]
    label, problems = _problems(tmp_path, data)
    assert any(p.startswith(f"{label}: robots[0].position_m: [10, -10.1] overlaps punctual_obstacles[0]") for p in problems)
    assert any(p.startswith(f"{label}: robots[1].position_m: [0, 6] overlaps the target's start") for p in problems)
    assert all("allowed: at least radius_m" in p for p in problems)


def test_duplicate_ids_are_rejected_in_each_id_space(tmp_path):
    data = _valid()
    data["robots"][1]["id"] = 1
    data["extended_obstacles"][0]["id"] = 2  # punctual_obstacles[1] has id 2
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: robots[1].id: 1 is already used by robots[0]; allowed: a robot id no other robot has",
        f"{label}: extended_obstacles[0].id: 2 is already used by punctual_obstacles[1]; allowed: an id no other obstacle has",
    ]


def test_generator_ids_must_not_collide_with_explicit_robots(tmp_path):
    data = _valid()
    data["robot_generator"]["first_id"] = 2
    label, problems = _problems(tmp_path, data)
    assert len(problems) == 1 and problems[0].startswith(f"{label}: robot_generator.first_id: 2 gives ids 2..4")


def test_generator_region_outside_the_map_is_rejected(tmp_path):
    data = _valid()
    data["robot_generator"]["region"] = [40.0, 40.0, 60.0, 60.0]
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: robot_generator.region: [40.0, 40.0, 60.0, 60.0] is not inside the map; "
        "allowed: -50 ≤ x ≤ 50 and -50 ≤ y ≤ 50"
    ]


def test_generator_without_room_reports_the_region(tmp_path):
    data = _valid()
    data["robot_generator"].update(count=50, region=[-20.0, -20.0, -18.0, -18.0])
    label, problems = _problems(tmp_path, data)
    assert len(problems) == 1 and problems[0].startswith(f"{label}: robot_generator: could not place robot")
    assert "allowed: a region with room for every robot" in problems[0]


def test_missing_target_is_required(tmp_path):
    data = _valid()
    del data["target"]
    label, problems = _problems(tmp_path, data)
    assert problems == [f"{label}: target: required; allowed: a mapping with keys path, speed_mps, start_delay_s"]


def test_yaml_syntax_error_gives_line_and_column(tmp_path):
    label, problems = _problems(tmp_path, "name: x\nrobots: [1, 2\nseed: 3\n")
    (line,) = problems
    assert line.startswith(f"{label}: line 3, column 5: YAML syntax error:")


def test_missing_file_is_named(tmp_path):
    path = tmp_path / "nowhere.yaml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.problems == [f"{path}: file not found"]


def test_duration_end_needs_duration_s(tmp_path):
    data = _valid()
    data["end"] = {"kind": "duration"}
    label, problems = _problems(tmp_path, data)
    assert problems == [f"{label}: end.duration_s: required when end.kind is 'duration'; allowed: a number of seconds > 0"]


def test_looping_path_needs_a_duration(tmp_path):
    data = _valid()
    data["target"]["path"]["loop"] = True
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: end.duration_s: required when target.path.loop is true (the path never ends); "
        "allowed: a number of seconds > 0"
    ]
    data["end"] = {"kind": "path_end", "duration_s": 30.0}
    assert load_scenario_data(data).target.path.loop


def test_scripted_obstacle_needs_two_waypoints(tmp_path):
    data = _valid()
    data["punctual_obstacles"][1]["waypoints_m"] = [[-5.0, 20.0]]
    label, problems = _problems(tmp_path, data)
    assert problems == [
        f"{label}: punctual_obstacles[1].waypoints_m: 1 point(s) are too few; allowed: a list of at least 2 points [x, y]"
    ]


def test_parameter_cross_checks(tmp_path):
    data = _valid()
    data["formation"] = {"radius_m": 3.0, "tolerance_m": 3.0}
    data["control"] = {"kp_per_s": 11.0}
    data["cell"] = {"closing_radius_m": 13.0}
    data["map"] = {"x_min_m": 50.0, "x_max_m": -50.0}
    label, problems = _problems(tmp_path, data)
    assert f"{label}: map.x_max_m: -50 is out of range; allowed: value > map.x_min_m (50)" in problems
    assert f"{label}: formation.tolerance_m: 3 is out of range; allowed: 0 < value < formation.radius_m (3)" in problems
    assert f"{label}: control.kp_per_s: 11 is out of range; allowed: 0 < value ≤ 1 / dt_s = 10 (eq. 19)" in problems
    assert any(p.startswith(f"{label}: cell.closing_radius_m: 13 is out of range; allowed: 0 < value ≤") for p in problems)


def test_everything_must_lie_inside_the_map(tmp_path):
    data = _valid()
    data["target"]["path"]["waypoints_m"].append([60.0, 6.0])
    data["robots"][1]["position_m"] = [3.0, -51.0]
    label, problems = _problems(tmp_path, data)
    allowed = "allowed: inside the map, -50 ≤ x ≤ 50 and -50 ≤ y ≤ 50"
    assert f"{label}: robots[1].position_m: [3, -51] is outside the map; {allowed}" in problems
    assert f"{label}: target.path.waypoints_m[2]: [60, 6] is outside the map; {allowed}" in problems


def test_no_robots_at_all_is_rejected(tmp_path):
    data = _valid()
    data["robots"] = []
    del data["robot_generator"]
    label, problems = _problems(tmp_path, data)
    assert problems == [f"{label}: robots: no robots; allowed: at least 1 robot, in robots or from robot_generator"]


def test_packaged_name_is_the_label(tmp_path):
    with pytest.raises(ScenarioError) as info:
        load_scenario("default", overrides={"robots": [{"id": 1, "position_m": [0, 0], "radius_m": 0.5}]})
    assert info.value.problems == ["scenarios/default.yaml: robots[0].radius_m: 0.5 is out of range; allowed: 0.2 ≤ value ≤ 0.4"]


# --- the command line ---------------------------------------------------------------------


def test_cli_prints_the_resolved_scenario_and_returns_0(capsys):
    assert main(["table2_linear"]) == 0
    out = capsys.readouterr().out
    assert load_scenario_data(yaml.safe_load(out)) == load_scenario("table2_linear")


def test_cli_accepts_the_subcommand_name_and_a_seed(capsys):
    assert main(["check-scenario", "sweep_n", "--seed", "11"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["seed"] == 11


@pytest.mark.parametrize(
    "content",
    [
        b"name: x\nrobots: [1, 2\n",  # YAML syntax error
        b"robots: []\ntarget: {path: {kind: line}}\nmap: {x_min_m: nope}\n",  # wrong type
        b"name: \xff\xfe\n",  # invalid UTF-8
        b"- just\n- a list\n",  # not a mapping
        b"",  # empty
    ],
)
def test_cli_returns_2_and_prints_problems_without_traceback(tmp_path, capsys, content):
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    assert main([str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(f"{path}: ")
    assert "Traceback" not in captured.err


def test_cli_reports_missing_files_directories_and_names(tmp_path, capsys):
    for arg, expected in [
        (str(tmp_path / "nope.yaml"), "file not found"),
        (str(tmp_path), "is a directory"),
        ("no_such_name", "no packaged scenario with this name; allowed: crowded, default"),
    ]:
        assert main([arg]) == 2
        err = capsys.readouterr().err
        assert expected in err and "Traceback" not in err


def test_cli_returns_2_for_bad_arguments(capsys):
    assert main(["default", "--seed", "many"]) == 2
    assert "Traceback" not in capsys.readouterr().err


# --- fuzzing ------------------------------------------------------------------------------

JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.text(max_size=6),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([10**400, -(10**400), 2**64, 0, -1, 1e308, -1e308, 1e-320]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.lists(st.floats(min_value=-1e308, max_value=1e308), max_size=3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
    st.lists(st.integers(-3, 3), min_size=4, max_size=4),
)


def _paths(node, prefix=()):
    """Every (container, key) path of a nested dict/list, outermost first."""
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _get(node, path):
    for key in path:
        node = node[key]
    return node


@st.composite
def mutated_scenarios(draw):
    data = _valid()
    for _ in range(draw(st.integers(1, 4))):
        paths = list(_paths(data))
        path = draw(st.sampled_from(paths))
        junk = draw(JUNK)
        action = draw(st.sampled_from(["replace", "add_key", "delete"]))
        if not path:
            if action == "replace":
                data = junk
                break
            continue
        parent = _get(data, path[:-1])
        if action == "replace":
            parent[path[-1]] = junk
        elif action == "add_key" and isinstance(parent, dict):
            parent[draw(st.text(max_size=6))] = junk
        elif isinstance(parent, dict):
            del parent[path[-1]]
        elif isinstance(parent, list):
            parent.pop(path[-1])
    return data


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_scenarios())
def test_random_mutations_give_a_scenario_or_a_scenario_error(data):
    try:
        sc = load_scenario_data(data, source="fuzz.yaml")
    except ScenarioError as exc:
        assert exc.problems and all(p.startswith("fuzz.yaml: ") for p in exc.problems)
        assert all("allowed" in p for p in exc.problems), exc.problems
    else:
        assert isinstance(sc, Scenario) and sc.robot_generator is None and sc.robots


# --- fuzzing the shipped scenarios, through the loader and the check-scenario command -------------

SHIPPED = sorted((Path(load_scenario.__code__.co_filename).parent.parent / "scenarios").glob("*.yaml"))
SHIPPED_IDS = [p.stem for p in SHIPPED]


def _field(path) -> str:
    """Return a data path the way the problems name it: ``robots[0].position_m``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else ("." if out else "") + str(p)
    return out


def _numeric_leaves(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _numeric_leaves(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _numeric_leaves(v, (*prefix, i))
    elif isinstance(node, int | float) and not isinstance(node, bool):
        yield prefix


def _set(data, path, value):
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _assert_clear(problems: list[str], label: str) -> None:
    """Every problem reads ``<file>: <field or line/column>: <what is wrong>`` and says what is allowed."""
    assert problems
    for p in problems:
        assert p.startswith(f"{label}: "), p
        where, sep, what = p[len(label) + 2:].partition(": ")
        assert where and sep and what, p
        assert "allowed" in p or "YAML syntax error" in what or where.startswith("line "), p
        assert "Traceback" not in p and "\n" not in p


def test_the_shipped_scenarios_are_fuzzed():
    assert {"default", "crowded", "table2_linear", "table3_mixed", "table3_script", "sweep_n"} <= set(SHIPPED_IDS)


@pytest.mark.parametrize("path", SHIPPED, ids=SHIPPED_IDS)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 1e300, -1e300], ids=["nan", "inf", "-inf", "huge", "-huge"])
def test_every_number_of_a_shipped_scenario_rejects_nan_inf_and_huge_values_naming_the_field(path, value):
    base = yaml.safe_load(path.read_text(encoding="utf-8"))
    leaves = list(_numeric_leaves(base))
    assert leaves
    for leaf in leaves:
        data = copy.deepcopy(base)
        _set(data, leaf, value)
        try:
            load_scenario_data(data, source="fuzz.yaml")
        except ScenarioError as exc:
            _assert_clear(exc.problems, "fuzz.yaml")
            last_key = max(i for i, p in enumerate(leaf) if isinstance(p, str))
            named = {_field(leaf[:j]) for j in range(last_key + 1, len(leaf) + 1)}
            if not any(p.startswith(f"fuzz.yaml: {f}:") for p in exc.problems for f in named):
                # A huge value can pass its own bounds and fail a check of the whole (a generator
                # with no room): then the problem names the parent and the field in its text.
                # Or a cross-check names the other field and this one in its text.
                assert math.isfinite(value), (leaf, exc.problems)
                parents = {_field(leaf[:j]) for j in range(1, last_key + 1)}
                assert any((p.startswith(f"fuzz.yaml: {f}:") and str(leaf[last_key]) in p) or f"{g} " in p
                           or f"{g})" in p for p in exc.problems for f in parents for g in named), (leaf, exc.problems)
        else:
            assert abs(value) != math.inf and not math.isnan(value), f"{_field(leaf)} accepted {value}"
            # A huge value some field accepts (a seed, a bound) must still give a finite scenario.


BAD_SCALARS = st.one_of(
    JUNK,
    st.sampled_from([math.nan, math.inf, -math.inf, -1, -1.0, -0.5, -1e9, 0, 0.0, "", "1.0", "nan", "yes", [], {},
                     [1.0], [math.nan, 0.0], {"x": 1.0}, None, True]),
)


@st.composite
def mutated_shipped(draw):
    """A shipped scenario (parsed) with 1–4 mutations: wrong types, deletions, NaN, negatives, unknown keys."""
    path = draw(st.sampled_from(SHIPPED), label="file")
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    for _ in range(draw(st.integers(1, 4), label="mutations")):
        paths = [p for p in _paths(data) if p]
        if not paths or not isinstance(data, dict):
            break
        where = draw(st.sampled_from(paths), label="path")
        parent = _get(data, where[:-1])
        action = draw(st.sampled_from(["replace", "replace", "negate", "delete", "unknown_key", "rename"]))
        if action == "replace":
            parent[where[-1]] = draw(BAD_SCALARS, label="value")
        elif action == "negate" and isinstance(parent[where[-1]], int | float) and not isinstance(parent[where[-1]], bool):
            parent[where[-1]] = -parent[where[-1]] - 1
        elif action == "delete":
            del parent[where[-1]]
        elif action == "unknown_key" and isinstance(parent, dict):
            parent[draw(st.sampled_from(["radius", "speed", "robotz", "Seed", "x", "dt"]))] = draw(BAD_SCALARS)
        elif action == "rename" and isinstance(parent, dict):
            parent[f"{where[-1]}_typo"] = parent.pop(where[-1])
    return path.stem, data


@pytest.mark.slow  # 300 mutated scenarios through the command: seconds
@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(case=mutated_shipped())
def test_mutated_shipped_scenarios_load_or_fail_clearly_through_the_command(case, tmp_path, capsys):
    name, data = case
    path = tmp_path / f"{name}.yaml"
    try:
        text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
    except yaml.YAMLError:
        return
    path.write_text(text, encoding="utf-8")
    code = main([str(path)])  # must not raise
    captured = capsys.readouterr()
    assert code in (0, 2), code
    assert "Traceback" not in captured.err and "Traceback" not in captured.out
    if code == 2:
        _assert_clear(captured.err.splitlines(), str(path))
        with pytest.raises(ScenarioError):
            load_scenario(path)
    else:
        resolved = load_scenario_text(captured.out, source="resolved.yaml")  # what it printed loads again
        assert resolved.robots


YAML_BREAKERS = st.sampled_from(["\t", ":", ": :", "[", "]", "{", "}", "- ", "&a ", "*nope", "!!python/name:os.system",
                                 "'", '"', "\n  -", "\n\t", "%", "@", "`", "|", ">", "? ", "#", ",", "\x00", "\ufeff",
                                 "---\n", "...\n", "!!binary xx", "<<: *x", "1e999", ".nan", "-.inf"])


@st.composite
def broken_yaml(draw):
    """The text of a shipped scenario with 1–3 edits: inserted YAML syntax, deleted spans, cut short."""
    path = draw(st.sampled_from(SHIPPED), label="file")
    text = path.read_text(encoding="utf-8")
    for _ in range(draw(st.integers(1, 3), label="edits")):
        at = draw(st.integers(0, len(text)), label="at")
        kind = draw(st.sampled_from(["insert", "insert", "delete", "truncate", "duplicate_line", "indent"]))
        if kind == "insert":
            text = text[:at] + draw(YAML_BREAKERS) + text[at:]
        elif kind == "delete":
            text = text[:at] + text[at + draw(st.integers(1, 40)):]
        elif kind == "truncate":
            text = text[:at]
        elif kind == "duplicate_line":
            start = text.rfind("\n", 0, at) + 1
            end = text.find("\n", at)
            line = text[start:end if end >= 0 else len(text)]
            text = text[:start] + line + "\n" + text[start:]
        else:
            start = text.rfind("\n", 0, at) + 1
            text = text[:start] + draw(st.sampled_from([" ", "   ", "\t"])) + text[start:]
    return path.stem, text


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(case=broken_yaml())
def test_broken_yaml_fails_clearly_with_exit_code_2(case, tmp_path, capsys):
    name, text = case
    path = tmp_path / f"{name}.yaml"
    path.write_bytes(text.encode("utf-8", errors="surrogatepass"))
    code = main([str(path)])  # must not raise
    captured = capsys.readouterr()
    assert code in (0, 2), code
    assert "Traceback" not in captured.err
    if code == 2:
        _assert_clear(captured.err.splitlines(), str(path))
    try:
        load_scenario(path)
    except ScenarioError as exc:
        assert code == 2
        _assert_clear(exc.problems, str(path))
    else:
        assert code == 0


def test_undecodable_bytes_are_a_clear_error(tmp_path, capsys):
    path = tmp_path / "binary.yaml"
    path.write_bytes(b"name: x\n\xff\xfe\x00garbage: [\n")
    assert main([str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{path}: ") and "Traceback" not in err
