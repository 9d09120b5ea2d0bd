"""Studies: experiments on a Dask cluster, cached per run, with provenance in every results file."""

from __future__ import annotations

import json
import re
import socket
import sys
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")
distributed = pytest.importorskip("distributed")

from encircle_lab.experiments import _table_task, scenario_run  # noqa: E402
from encircle_lab.provenance import code_version, library_version  # noqa: E402
from encircle_lab.run_records import RunSpec, RunStore  # noqa: E402
from encircle_lab.study import RunsFailed, Study  # noqa: E402
from encircle_msgs_py.scenario import load_scenario  # noqa: E402

from encircle_lab import cli  # noqa: E402

TINY = ["--tiny", "--quiet"]


@pytest.fixture(scope="module")
def cluster():
    """Two worker processes and a scheduler on 127.0.0.1, stopped when the module's tests end."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, worker_dashboard_address=None) as c:
        yield c.scheduler_address


def _without_provenance(folder: Path, name: str) -> tuple[dict, str]:
    data = json.loads((folder / name / f"{name}.json").read_text())
    data.pop("provenance")
    text = (folder / name / f"{name}.md").read_text()
    return data, text.split("\n## Provenance")[0]


@pytest.mark.slow
def test_a_tiny_experiment_on_a_dask_cluster_equals_the_local_pool_bit_for_bit(cluster, tmp_path):
    assert cli.main(["experiment", "table2", *TINY, "--jobs", "1", "--out", str(tmp_path / "local")]) == 0
    assert cli.main(["experiment", "table2", *TINY, "--cluster", cluster, "--out", str(tmp_path / "dask")]) == 0
    local, local_md = _without_provenance(tmp_path / "local", "table2")
    remote, remote_md = _without_provenance(tmp_path / "dask", "table2")
    assert remote == local and remote_md == local_md  # every float compared exactly
    p = json.loads((tmp_path / "dask" / "table2" / "table2.json").read_text())["provenance"]
    assert p["executor"]["kind"] == "dask" and p["executor"]["scheduler"] == cluster
    assert len(p["executor"]["workers"]) == 2 and p["runs"] == {**p["runs"], "total": 2, "cached": 0, "computed": 2}
    assert all(w["code_version"] == code_version() for w in p["executor"]["workers"].values())
    assert "Dask cluster" in (tmp_path / "dask" / "table2" / "table2.md").read_text()


def _broken_run() -> RunSpec:
    good = scenario_run(_table_task, load_scenario("table2_linear", seed=7))
    text = good.args.replace("\ndt_s: 0.1\n", "\ndt_s: -1.0\n", 1)  # refused on the worker
    assert text != good.args
    return RunSpec(_table_task, text, "table2_linear", 7, text)


@pytest.mark.slow
def test_a_run_that_raises_on_the_cluster_is_reported_with_its_scenario_and_seed(cluster, tmp_path):
    with Study(tmp_path, cluster=cluster, progress=False, retries=0) as study, pytest.raises(RunsFailed) as err:
        study.run("table2", [_broken_run()])
    message = str(err.value)
    assert "1 of 1 run(s) of table2 failed" in message
    assert "scenario table2_linear, seed 7: ScenarioError" in message


def test_a_run_that_raises_locally_is_reported_and_the_others_are_kept(tmp_path):
    good = scenario_run(_table_task, load_scenario("table2_linear", seed=1, overrides={
        "end": {"kind": "duration", "duration_s": 0.2}}))
    with Study(tmp_path, jobs=1, progress=False) as study, pytest.raises(RunsFailed) as err:
        study.run("table2", [good, _broken_run()])
    assert "scenario table2_linear, seed 7: ScenarioError" in str(err.value)
    assert len(list((tmp_path / "table2" / "runs").glob("*.json"))) == 1  # the good run is recorded


def test_a_cluster_address_nobody_listens_on_fails_fast_naming_the_option(tmp_path, capsys):
    with socket.socket() as s:  # a port that was free a moment ago: nobody listens on it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = cli.main(["experiment", "fig7", "--quiet", "--out", str(tmp_path), "--cluster", f"tcp://127.0.0.1:{port}",
                   "--cluster-timeout", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--cluster" in err[0] and "no Dask scheduler answered" in err[0]
    assert not (tmp_path / "fig7").exists()
    assert cli.main(["experiment", "fig7", "--quiet", "--out", str(tmp_path), "--cluster", "host:port"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--cluster host:port: not a scheduler address" in err[0]


def test_runs_are_recorded_taken_back_on_a_second_call_and_made_again_with_fresh(tmp_path):
    out = str(tmp_path)
    assert cli.main(["experiment", "fig7", "--quiet", "--out", out]) == 0
    first = json.loads((tmp_path / "fig7" / "fig7.json").read_text())
    records = sorted((tmp_path / "fig7" / "runs").glob("*.json"))
    assert len(records) == 5 and first["provenance"]["runs"]["cached"] == 0
    records[0].unlink()  # as if the first call had been interrupted before this run finished
    assert cli.main(["experiment", "fig7", "--quiet", "--out", out, "--resume"]) == 0
    second = json.loads((tmp_path / "fig7" / "fig7.json").read_text())
    assert second["provenance"]["runs"] == {**second["provenance"]["runs"], "cached": 4, "computed": 1}
    assert second["results"] == first["results"]
    assert cli.main(["experiment", "fig7", "--quiet", "--out", out, "--fresh"]) == 0
    third = json.loads((tmp_path / "fig7" / "fig7.json").read_text())
    assert third["provenance"]["runs"]["cached"] == 0 and third["results"] == first["results"]


def test_a_scenario_run_is_taken_back_from_its_record_by_its_resolved_scenario(tmp_path):
    def runs(duration_s: float) -> list[RunSpec]:
        return [scenario_run(_table_task, load_scenario("table2_linear", seed=s, overrides={
            "end": {"kind": "duration", "duration_s": duration_s}})) for s in (1, 2)]

    with Study(tmp_path, jobs=1, progress=False) as study:
        first = study.run("table2", runs(0.2))
        assert study.stats["computed"] == 2
        study.begin()
        assert study.run("table2", runs(0.2)) == first and study.stats["cached"] == 2
        study.begin()
        study.run("table2", runs(0.3)[:1])  # another resolved scenario: another key
        assert study.stats["computed"] == 1
    assert len(list((tmp_path / "table2" / "runs").glob("table2_linear-s0[12]-*.json"))) == 3


def test_a_record_is_only_taken_for_the_same_spec_seed_and_code_version(tmp_path):
    spec = RunSpec(len, "abc", "x", 3, "resolved: yaml")
    store = RunStore(tmp_path)
    store.put(spec, spec.key(), 3, "host", 0.1)
    assert store.get(spec, spec.key())["result"] == 3
    for other in (RunSpec(len, "abc", "x", 3, "resolved: other"), RunSpec(len, "abc", "x", 4, "resolved: yaml")):
        assert store.get(other, other.key()) is None
    assert store.get(spec, spec.key("another code version")) is None
    assert re.fullmatch(r"[0-9a-f]{64}", code_version())


def test_every_results_file_says_where_it_came_from(tmp_path):
    assert cli.main(["experiment", "fig7", "--quiet", "--out", str(tmp_path)]) == 0
    p = json.loads((tmp_path / "fig7" / "fig7.json").read_text())["provenance"]
    assert p["commit"] is None or re.fullmatch(r"[0-9a-f]{40}", p["commit"])
    assert p["clean"] in (True, False, None)
    assert p["command"].startswith("encircle experiment fig7 --quiet --out ")
    assert p["machine"]["cores"] >= 1 and p["machine"]["memory_gib"] > 0 and p["machine"]["cpu"]
    assert set(p["versions"]) == {"python", "numpy", "shapely", "filterpy", "rclpy"}
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00", p["date_utc"]) and p["wall_s"] >= 0
    md = (tmp_path / "fig7" / "fig7.md").read_text()
    assert "## Provenance" in md and p["versions"]["numpy"] in md and p["command"] in md
    assert library_version("no_such_distribution_here") == "absent"


def _die_once(marker: str) -> str:
    """Kill this worker process the first time (as a machine lost mid-run would), answer the second."""
    import os

    if not os.path.exists(marker):
        Path(marker).write_text("died")
        os._exit(1)
    return "answered"


@pytest.mark.slow
def test_a_run_whose_worker_dies_is_given_to_another_worker(cluster, tmp_path):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test file
    try:
        with Study(tmp_path, cluster=cluster, progress=False) as study:
            assert study.run("lost", [RunSpec(_die_once, str(tmp_path / "died"), "none", 0, "x")]) == ["answered"]
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert (tmp_path / "died").read_text() == "died"
