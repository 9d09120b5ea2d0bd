"""``encircle experiment safety`` on a tiny configuration: every shipped scenario, both noise conventions."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from encircle_lab.safety import CLASSES, CONVENTIONS, HIST_EDGES_M  # noqa: E402
from encircle_msgs_py.scenario import available_scenarios, load_scenario  # noqa: E402
from matplotlib import image as mpimg  # noqa: E402

from encircle_lab import cli  # noqa: E402

pytestmark = pytest.mark.slow  # the module's fixture runs a tiny safety sweep


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    assert cli.main(["experiment", "safety", "--quick", "--jobs", "1", "--out", str(out), "--quiet"]) == 0
    return out / "safety"


def test_every_scenario_convention_and_seed_has_its_run_files(folder):
    names = available_scenarios()
    expected = {f"{n}-{c}-s{s:02d}" for n in names for c in CONVENTIONS for s in range(2)}
    assert {p.name.rsplit("-", 1)[0] for p in (folder / "runs").iterdir()} == expected
    # the benchmark's first two generated scenes join, from the benchmark's own run records
    assert len(list((folder.parent / "benchmark" / "runs").iterdir())) == 2 * len(CONVENTIONS)
    with (folder / "runs.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(expected) + 2 * len(CONVENTIONS)
    assert {(r["scenario"], r["convention"]) for r in rows} == {(n, c) for n in [*names, "generated"]
                                                                for c in CONVENTIONS}
    data = json.loads((folder / "safety.json").read_text())
    assert data["config"]["tiny"] is True and data["config"]["seeds"] == 2
    assert data["summary"]["collisions_total"] == sum(int(r["collisions"]) for r in rows)
    assert set(data["summary"]["per_scenario"]) == {*names, "generated"}


def test_each_run_holds_ordered_clearance_statistics_that_agree_with_the_metrics(folder):
    for path in (folder / "runs").iterdir():
        run = json.loads(path.read_text())["result"]
        assert run["steps"] == 10  # 1 s at dt 0.1 s
        values = []
        for cls in CLASSES:
            k = run["classes"][cls]
            if k["min_m"] is None:  # nothing to measure: a scene without obstacles
                sc = load_scenario(run["scenario"])
                assert cls == "robot_obstacle" and not sc.punctual_obstacles and not sc.extended_obstacles
                continue
            assert k["min_m"] <= k["p1_m"] <= k["p5_m"] <= k["p50_m"]
            assert sum(k["hist"]) == k["steps"] == run["steps"] and len(k["hist"]) == len(HIST_EDGES_M) - 1
            values.append(k["min_m"])
        assert min(values) == pytest.approx(run["min_clearance_m"], abs=1e-12)
        assert (run["collisions"] > 0) == (min(values) < 0.0)


def test_the_reference_convention_is_collision_free_on_the_tiny_runs(folder):
    data = json.loads((folder / "safety.json").read_text())
    assert data["summary"]["per_convention"]["reference"]["collisions"] == 0


def test_the_summary_and_the_figure_report_the_numbers(folder):
    text = (folder / "summary.md").read_text()
    data = json.loads((folder / "safety.json").read_text())
    assert text.startswith("# Safety evidence")
    assert f"**Collisions: {data['summary']['collisions_total']}.**" in text
    for name in [*available_scenarios(), "generated"]:
        assert f"| {name} | reference |" in text and f"| {name} | paper |" in text
    assert "the benchmark's generated scenes 0..1" in text
    pixels = mpimg.imread(folder / "safety.png")
    assert pixels.shape[:2] == (800, 1400) and pixels[..., :3].std() > 0.05
    rr = data["summary"]["per_convention"]["reference"]["classes"]["robot_robot"]
    assert math.isfinite(rr["min_m"]) and np.sum(rr["hist"]) == rr["steps"]


def test_a_resumed_experiment_reuses_the_written_runs(folder):
    from encircle_lab.safety import experiment_safety

    before = json.loads((folder / "safety.json").read_text())
    experiment_safety(seeds=2, jobs=1, out=folder.parent, tiny=True, progress=False, resume=True)
    after = json.loads((folder / "safety.json").read_text())
    assert after["config"]["resumed"] == len(after["runs"]) == len(before["runs"])
    assert after["provenance"]["runs"]["cached"] == len(after["runs"]) and before["provenance"]["runs"]["cached"] == 0
    assert "## Provenance" in (folder / "summary.md").read_text()
    assert after["summary"]["collisions_total"] == before["summary"]["collisions_total"]


def test_the_detection_bound_option_reaches_every_run_and_the_summary(folder, tmp_path):
    from encircle_lab.safety import experiment_safety

    data = json.loads((folder / "safety.json").read_text())
    assert data["config"]["detection_bound"] is True
    assert all(r["detection_bound"] is True for r in data["runs"])
    out = experiment_safety(1, 1, tmp_path, tiny=True, progress=False, scenarios=["table2_linear"],
                            detection_bound=False)
    runs = json.loads((out / "safety.json").read_text())["runs"]
    assert runs and all(r["detection_bound"] is False for r in runs)
    assert "detection_bound` off" in (out / "summary.md").read_text()
