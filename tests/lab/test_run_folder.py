"""A run folder holds one run: ``--out`` on an earlier run is refused untouched, or replaced whole with ``--force``."""

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from encircle_msgs_py.scenario import resolved_yaml

from encircle_lab import cli
from tests.support.scenarios import tiny_scenario

RUN_TIMEOUT_S = 120


def folder_hashes(folder: Path) -> dict[str, str]:
    """Return every file under ``folder`` (relative path) with the SHA-256 of its bytes."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def earlier_run(tmp_path_factory):
    """A finished harness run (seed 1) and the scenario file it ran."""
    root = tmp_path_factory.mktemp("run_folder")
    scenario_path = root / "tiny.yaml"
    scenario_path.write_text(resolved_yaml(tiny_scenario(0.3)))
    out = root / "run"
    assert cli.main(["run", "--mode", "harness", "--quiet", "--scenario", str(scenario_path), "--seed", "1",
                     "--out", str(out)]) == 0
    return scenario_path, out


@pytest.mark.parametrize("mode", ["harness", "ros"])
def test_an_earlier_run_folder_is_refused_and_left_byte_identical(earlier_run, mode, capsys):
    scenario_path, out = earlier_run
    before = folder_hashes(out)
    assert {"scenario.yaml", "metrics.json", "trajectories.npz"} <= before.keys()
    capsys.readouterr()
    code = cli.main(["run", "--mode", mode, "--quiet", "--scenario", str(scenario_path), "--seed", "9",
                     "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "--out" in err and "--force" in err, err
    assert folder_hashes(out) == before


def test_force_replaces_the_earlier_run_whole(earlier_run, tmp_path, capsys):
    scenario_path, earlier = earlier_run
    out = tmp_path / "run"
    subprocess.run(["cp", "-a", str(earlier), str(out)], check=True, timeout=30)
    (out / "notes-of-the-old-run.txt").write_text("old")
    assert cli.main(["run", "--mode", "harness", "--quiet", "--force", "--scenario", str(scenario_path),
                     "--seed", "9", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert "notes-of-the-old-run.txt" not in names
    assert yaml.safe_load((out / "scenario.yaml").read_text())["seed"] == 9
    assert json.loads((out / "metrics.json").read_text())["seed"] == 9


def test_force_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    (tmp_path / "thesis.tex").write_text("precious")
    assert cli.main(["run", "--mode", "harness", "--quiet", "--force", "--duration", "0.2",
                     "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "not a run folder" in err
    assert [p.name for p in tmp_path.iterdir()] == ["thesis.tex"]


def test_an_empty_folder_is_taken(tmp_path, earlier_run):
    scenario_path, _ = earlier_run
    assert cli.main(["run", "--mode", "harness", "--quiet", "--scenario", str(scenario_path),
                     "--out", str(tmp_path)]) == 0
    assert (tmp_path / "metrics.json").exists()


@pytest.mark.parametrize("mode", ["harness", "ros"])
def test_an_out_that_cannot_be_written_is_refused(tmp_path, mode, capsys):
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    for out in (a_file, a_file / "below"):
        assert cli.main(["run", "--mode", mode, "--quiet", "--duration", "0.2", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and f"--out {out}" in err, err
    assert a_file.read_text() == "x"


def test_a_read_only_out_is_refused(tmp_path, capsys):
    read_only = tmp_path / "ro"
    read_only.mkdir()
    mounted = shutil.which("mount") is not None and subprocess.run(
        ["mount", "--bind", "-o", "ro", str(read_only), str(read_only)], capture_output=True, timeout=10).returncode == 0
    if not mounted:
        if os.geteuid() == 0:
            pytest.skip("cannot bind-mount read-only here (root, so file modes do not stop writes)")
        read_only.chmod(0o555)
    try:
        assert cli.main(["run", "--mode", "ros", "--quiet", "--duration", "0.2",
                         "--out", str(read_only / "run")]) == 2
        err = capsys.readouterr().err
        assert "--out" in err and "cannot be written" in err, err
    finally:
        if mounted:
            subprocess.run(["umount", str(read_only)], timeout=10)
        else:
            read_only.chmod(0o755)
