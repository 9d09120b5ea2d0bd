"""The paper's experiments on a tiny configuration: each writes its figure, table and data."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from encircle_lab.experiments import (  # noqa: E402
    EXPERIMENTS,
    FIG5_PAPER_MEAN_M,
    FIG7_CASES,
    fig5_errors,
    fig7_path,
    run_experiment,
    run_tasks,
)
from matplotlib import image as mpimg  # noqa: E402

from encircle_lab import cli  # noqa: E402

pytestmark = pytest.mark.slow  # the module's fixture runs every experiment on its tiny configuration

SIZES = {"fig5": (1300, 550), "table1": (1200, 500), "table2": (1200, 800), "table3": (1200, 800),
         "fig7": (1200, 600), "loss": (1200, 800)}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    for name in EXPERIMENTS:
        run_experiment(name, out=out, tiny=True, jobs=1, progress=False)
    return out


def load(results, name):
    folder = results / name
    return (mpimg.imread(folder / f"{name}.png"), (folder / f"{name}.md").read_text(),
            json.loads((folder / f"{name}.json").read_text()))


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_each_experiment_writes_a_real_figure_a_comparison_table_and_its_data(results, name):
    pixels, table, data = load(results, name)
    width, height = SIZES[name]
    assert pixels.shape[:2] == (height, width)
    assert pixels[..., :3].std() > 0.05
    assert len(np.unique((pixels[..., :3].reshape(-1, 3) * 255).round(), axis=0)) >= 16
    assert table.startswith("# ") and "paper" in table.lower() and "ours" in table.lower()
    assert "noise convention" in table.lower()
    assert data["config"]["tiny"] is True


def test_fig5_error_falls_with_n_and_is_compared_row_by_row(results):
    _, table, data = load(results, "fig5")
    rows = [line for line in table.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert len(rows) == 15
    assert rows[0].startswith(f"| 1 | {FIG5_PAPER_MEAN_M[0]:.3f} |")
    mean = np.array(data["summary"]["reference"]["mean_m"])
    assert mean[0] > mean[6] > mean[14]
    assert len(data["runs"]) == 2 and all(len(r["mean_error_m"]["paper"]) == 15 for r in data["runs"])
    wide = np.array(data["summary"]["paper"]["mean_m"])
    assert np.all(wide > mean)  # σ_CAM 0.3 m against 0.1 m


def test_fig5_set_up_gives_the_0_1253_over_root_n_law():
    for n in (1, 9):
        errors = fig5_errors(n, 300, 0.1, np.random.default_rng(n))
        assert errors.mean() == pytest.approx(0.1253 / np.sqrt(n), rel=0.2)


def test_table1_consensus_shrinks_every_block_of_robot_1(results):
    _, table, data = load(results, "table1")
    assert data["labels"] == ["R1 (self)", "R2", "R3", "R4", "T"]
    for cov in ("faithful", "corrected"):
        s = data["summary"][cov]
        assert np.all(np.array(s["after_mean"]) < np.array(s["before_mean"]))
    faithful = np.array(data["summary"]["faithful"]["after_mean"])
    corrected = np.array(data["summary"]["corrected"]["after_mean"])
    np.testing.assert_allclose(corrected, faithful / 2.0, rtol=0.05)  # σ of (ĝ·F)⁻¹ with ĝ = 4
    assert table.count("| paper |") == 5


@pytest.mark.parametrize("name", ["table2", "table3"])
def test_the_metric_tables_hold_every_robot_and_no_collision(results, name):
    _, table, data = load(results, name)
    assert sorted(data["summary"]["mu_distance"], key=int) == ["1", "2", "3", "4", "5"]
    assert data["safety"]["collisions_total"] == 0
    assert table.count("| ours |") == 4 + 3 and table.count("paper |") == 4  # 4 metrics, 3 smoothness figures
    assert table.count("| goal met |") == 3 and set(data["goals"]) == {"1", "2", "3", "4", "5"}
    dynamics = [run["metrics"]["robots"]["5"]["dynamics"] for run in data["runs"]]
    assert dynamics == (["linear"] * 2 if name == "table2" else ["unicycle"] * 2)
    assert {run["metrics"]["robots"]["3"]["dynamics"] for run in data["runs"]} == {"linear"}  # the paper's R3


def test_fig7_reproduces_the_reference_paths(results):
    _, table, data = load(results, "fig7")
    for r in data["results"]:
        assert r["steps"] == r["case"]["ref_steps"], r["case"]["name"]
        assert r["first_error_m"] < 5e-3
        assert r["length_m"] == pytest.approx(r["case"]["ref_length_m"], abs=0.1)
    assert len(data["results"]) == len(FIG7_CASES)
    unweighted = [fig7_path(c) for c in FIG7_CASES if c.weighting == "none"][0]
    assert unweighted[:, 1].min() == pytest.approx(-5.14, abs=5e-3)


def _square(x: int) -> int:
    return x * x


def test_tasks_run_in_parallel_processes_in_order():
    assert run_tasks(_square, list(range(6)), jobs=2, label="squares", progress=False) == [0, 1, 4, 9, 16, 25]


def test_the_experiment_command_runs_tiny_and_rejects_bad_seeds(tmp_path, capsys):
    assert cli.main(["experiment", "table2", "--tiny", "--jobs", "1", "--out", str(tmp_path), "--quiet"]) == 0
    assert "Table II" in capsys.readouterr().out
    assert (tmp_path / "table2" / "table2.png").exists()
    assert cli.main(["experiment", "fig7", "--seeds", "0", "--out", str(tmp_path), "--quiet"]) == 2


def test_the_loss_experiment_covers_every_level_without_collisions(results):
    _, table, data = load(results, "loss")
    assert sorted(data["summary"], key=float) == ["0", "0.1", "0.3", "0.5"]
    assert all(row["collisions_total"] == 0 for row in data["summary"].values())
    assert {r["packet_loss"] for r in data["runs"]} == {0.0, 0.1, 0.3, 0.5}
    assert table.count("| ") >= 6 and "50 %" in table
