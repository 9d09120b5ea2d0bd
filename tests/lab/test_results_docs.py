"""The docs' result blocks are made from the results files, and stale results are found."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from encircle_lab.results_docs import (
    BLOCK_SOURCES,
    BLOCKS,
    RESULT_FILES,
    blocks,
    dependency_paths,
    doc_files,
    load,
    rewrite,
    stale_results,
)

from encircle_lab import cli

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results"
DECIMAL = re.compile(r"(?<![\w.])[−+-]?\d+\.\d+")


def _leaves(value) -> list[float]:
    if isinstance(value, dict):
        return [x for v in value.values() for x in _leaves(v)]
    if isinstance(value, list):
        return [x for v in value for x in _leaves(v)]
    return [float(value)] if isinstance(value, (int, float)) and not isinstance(value, bool) else []


def _shown(text: str) -> list[str]:
    return [m.replace("−", "-").lstrip("+") for m in DECIMAL.findall(text)]


def test_every_results_block_of_the_docs_is_what_the_results_files_give():
    found = {}
    for path in doc_files(ROOT):
        text = path.read_text()
        assert rewrite(text, RESULTS) == text, f"{path.name}: run ./scripts/encircle results tables"
        found.update(blocks(text))
    assert set(found) == set(BLOCKS)  # every block is shown somewhere


def test_every_decimal_number_in_a_block_is_a_number_of_its_results_files():
    for path in doc_files(ROOT):
        for name, body in blocks(path.read_text()):
            sources = BLOCK_SOURCES.get(name, (name,))
            leaves = [x for source in sources for x in _leaves(load(RESULTS, source))]
            formatted: dict[int, set[str]] = {}
            for shown in _shown(body):
                places = len(shown.split(".")[1])
                if places not in formatted:
                    # a share may be shown as a percentage (the benchmark's "{:.1%}")
                    formatted[places] = {f"{x:.{places}f}" for x in leaves} | {f"{100 * x:.{places}f}" for x in leaves}
                assert shown in formatted[places], f"{path.name}, block {name}: {shown} is in no results file of {sources}"


def test_a_changed_result_changes_its_block(tmp_path):
    shutil.copytree(RESULTS, tmp_path / "results", ignore=shutil.ignore_patterns("*.png", "*.gif", "runs"))
    path = tmp_path / "results" / RESULT_FILES["table2"]
    data = json.loads(path.read_text())
    data["summary"]["mu_distance"]["1"] = [0.5, 0.25]
    path.write_text(json.dumps(data))
    assert "+0.500 ± 0.250" in BLOCKS["table2"](tmp_path / "results")


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout.strip()


def test_results_older_than_their_code_are_listed(tmp_path):
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    deps = dependency_paths("fig7", ROOT)
    last = _git("log", "-1", "--format=%H", "--", *deps)
    try:
        before = _git("rev-parse", f"{last}^")
    except subprocess.CalledProcessError:
        pytest.skip("the history before the code's last change is not in this clone")
    results = tmp_path / "results"
    for name, commit in (("fig7", _git("rev-parse", "HEAD")), ("table1", before), ("table2", None)):
        data = json.loads((RESULTS / RESULT_FILES[name]).read_text())
        data["provenance"] = {"commit": commit, "clean": True} if commit else None
        if name == "table1":  # its code includes fig7's, so it changed in `last` too
            assert set(deps) <= set(dependency_paths(name, ROOT))
        (results / RESULT_FILES[name]).parent.mkdir(parents=True)
        (results / RESULT_FILES[name]).write_text(json.dumps(data))
    lines = stale_results(ROOT, results)
    assert len(lines) == 2 and not any("fig7" in line for line in lines)
    # table1's code includes fig7's, so it changed in `last` or later (the agent core, which fig7 does not run).
    table1_last = _git("log", "-1", "--format=%H", "--", *dependency_paths("table1", ROOT))
    assert any("table1.json: made at " + before[:8] in line and table1_last[:8] in line for line in lines)
    assert any("table2.json: records no commit" in line for line in lines)
    assert cli.main(["results", "check", "--results", str(results), "--root", str(ROOT)]) == 1


def test_each_experiment_depends_on_the_modules_its_runs_call():
    fig7 = dependency_paths("fig7", ROOT)
    table2 = dependency_paths("table2", ROOT)
    assert "src/encircle_agent/encircle_agent/control.py" in fig7 and "src/encircle_lab/encircle_lab/harness.py" not in fig7
    assert {"src/encircle_lab/encircle_lab/harness.py", "src/encircle_agent/encircle_agent/cell.py",
            "src/encircle_msgs_py/encircle_msgs_py/scenarios"} <= set(table2)
    assert "src/encircle_lab/encircle_lab/safety.py" in dependency_paths("safety", ROOT)
    for name in RESULT_FILES:
        assert all((ROOT / p).exists() for p in dependency_paths(name, ROOT))
