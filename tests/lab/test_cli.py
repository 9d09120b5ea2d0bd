"""The command line answers bad input with a message and exit code 2, never a traceback."""

import json

from encircle_lab import cli


def test_run_with_too_many_robots_is_refused_with_the_allowed_range(capsys):
    assert cli.main(["run", "--mode", "harness", "--robots", "30", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--robots" in err and "allowed: 1 ≤ n ≤ 5" in err


def test_run_with_an_unknown_scenario_lists_the_shipped_ones(capsys):
    assert cli.main(["run", "--mode", "harness", "--scenario", "nope"]) == 2
    assert "table2_linear" in capsys.readouterr().err


def test_harness_run_writes_the_run_folder_and_prints_the_table(tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli.main(["run", "--mode", "harness", "--duration", "1.0", "--robots", "3", "--quiet",
                   "--out", str(out)])
    assert rc == 0
    assert "μ_distance" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("scenario", "seed", "steps", "collisions", "min_clearance_m", "time_to_encircle_s", "robots"):
        assert key in metrics
    assert metrics["steps"] == 10 and sorted(metrics["robots"]) == ["1", "2", "3"]
    assert (out / "scenario.yaml").exists() and (out / "metrics.md").exists()


def test_run_refuses_timeouts_that_would_fail_the_whole_team(capsys):
    assert cli.main(["run", "--command-timeout", "1", "--round-timeout", "0.5", "--quiet"]) == 2
    assert "must exceed twice the round timeout" in capsys.readouterr().err
    assert cli.main(["run", "--world-timeout", "-3", "--quiet"]) == 2
    assert "--world-timeout: -3.0 is not a positive number" in capsys.readouterr().err


def test_run_refuses_a_respawn_delay_that_is_negative_or_without_respawn(capsys):
    assert cli.main(["run", "--respawn", "--respawn-delay", "-1", "--quiet"]) == 2
    assert "--respawn-delay: -1.0 is not a number of seconds >= 0" in capsys.readouterr().err
    assert cli.main(["run", "--respawn", "--respawn-delay", "nan", "--quiet"]) == 2
    assert "--respawn-delay: nan" in capsys.readouterr().err
    assert cli.main(["run", "--respawn-delay", "3", "--quiet"]) == 2
    assert "only means something with --respawn" in capsys.readouterr().err


def test_a_non_positive_duration_blames_the_option_not_a_scenario_file(capsys):
    for value in ("-5", "0", "nan"):
        assert cli.main(["run", "--mode", "harness", "--duration", value, "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.endswith(f"--duration: {float(value):g} is not a positive number of seconds"), err
        assert "scenario" not in err and "yaml" not in err and len(err.splitlines()) == 1


def test_ros_only_options_are_refused_in_harness_mode_in_one_line(capsys):
    for option in (["--robots-in-one-process"], ["--realtime"], ["--respawn"], ["--only", "world"],
                   ["--robot-ids", "1,2"], ["--command-timeout", "20"], ["--world-timeout", "5"]):
        assert cli.main(["run", "--mode", "harness", "--quiet", *option]) == 2, option
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and option[0] in err and "--mode ros" in err, err
