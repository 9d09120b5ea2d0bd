"""The report: every file is a real, non-blank image of its size, made from the recording alone."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("matplotlib")

from encircle_msgs_py.scenario import load_scenario  # noqa: E402
from encircle_world.recording import RECORDING_DIR, run_recorded  # noqa: E402
from encircle_world.report import (  # noqa: E402
    IMAGE_SIZES,
    REPORT_DIR,
    formation_errors,
    load_run,
    make_report,
    pick_stage,
)
from matplotlib import image as mpimg  # noqa: E402
from PIL import Image  # noqa: E402

from encircle_world import cli  # noqa: E402

SHORT = {"end": {"kind": "duration", "duration_s": 3.0}, "consensus": {"rounds": 3}}
PLOTS = ["scene.png", "localisation_R3.png", "target_error.png", "cell_construction.png", "formation_errors.png"]


def expected_size(name: str) -> tuple[int, int]:
    return IMAGE_SIZES["localisation.png" if name.startswith("localisation_") else name]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("report_run")
    result = run_recorded(load_scenario("default", overrides=SHORT), out)
    files = make_report(out)
    return out, result, files


def assert_real_image(pixels: np.ndarray, size: tuple[int, int], what: str) -> None:
    """An image of ``size`` (width, height) with content: spread-out pixels and many colours."""
    width, height = size
    assert pixels.shape[:2] == (height, width), what
    rgb = pixels[..., :3].astype(float)
    rgb = rgb / 255.0 if rgb.max() > 1.0 else rgb
    assert rgb.std() > 0.05, f"{what} is nearly blank"
    colours = np.unique((rgb.reshape(-1, 3) * 255).round().astype(np.uint8), axis=0)
    assert len(colours) >= 16, f"{what} has only {len(colours)} colours"
    assert (rgb.mean(axis=2) < 0.5).mean() > 0.002, f"{what} has almost no dark (drawn) pixels"


def test_the_report_writes_every_file(run):
    out, _, files = run
    assert [f.name for f in files[:5]] == PLOTS
    assert {f.name for f in files} >= {*PLOTS, "animation.gif"}
    assert all(f.parent == out / REPORT_DIR for f in files)
    if shutil.which("ffmpeg"):
        assert (out / REPORT_DIR / "animation.mp4").stat().st_size > 0


@pytest.mark.parametrize("name", PLOTS)
def test_every_plot_is_a_real_image_of_the_expected_size(run, name):
    out, _, _ = run
    path = out / REPORT_DIR / name
    assert_real_image(mpimg.imread(path), expected_size(name), name)
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == expected_size(name)


def test_the_animation_is_a_gif_of_many_different_frames(run):
    out, _, _ = run
    with Image.open(out / REPORT_DIR / "animation.gif") as gif:
        assert gif.format == "GIF" and gif.size == IMAGE_SIZES["animation.gif"]
        assert gif.n_frames == 30  # one per recorded truth step (t_1..t_30), under MAX_FRAMES
        gif.seek(0)
        first = np.asarray(gif.convert("RGB"))
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"))
    assert_real_image(first, IMAGE_SIZES["animation.gif"], "frame 0")
    assert np.mean(np.any(first != last, axis=2)) > 0.01  # the robots and the zoom moved


def test_the_recording_alone_gives_the_run_back(run):
    out, result, _ = run
    data = load_run(out)
    assert data.robot_ids == result.robot_ids and data.steps == 30
    assert data.dt_s == pytest.approx(0.1)
    np.testing.assert_array_equal(data.robots_m[1:], result.positions_m[1:])
    np.testing.assert_array_equal(data.target_m[1:], result.target_m[1:])
    np.testing.assert_array_equal(data.estimates_m[:-1], result.estimates_m)
    np.testing.assert_array_equal(data.target_estimates_m[:-1], result.target_estimates_m)
    scenario = result.scenario
    assert data.formation_radius_m == pytest.approx(scenario.formation.radius_m, abs=1e-9)
    assert data.radii_m == {r.id: r.radius_m for r in scenario.robots}
    assert data.unicycle == {r.id: r.dynamics == "unicycle" for r in scenario.robots}
    assert sorted(data.extended_m) == [o.id for o in scenario.extended_obstacles]
    assert list(data.moving_obstacles) == [o.motion != "static" for o in scenario.punctual_obstacles]
    assert {(k, i) for k, i, _ in data.stages} == {(k, i) for k in (0, 10, 20) for i in result.robot_ids}
    assert pick_stage(data, 3)[1] == 3


def test_formation_errors_are_the_distance_to_the_circle(run):
    out, result, _ = run
    data = load_run(out)
    dist, spacing = formation_errors(data)
    expected = np.linalg.norm(result.positions_m[1:] - result.target_m[1:, None], axis=2) - 3.0
    np.testing.assert_allclose(dist[1:], expected, atol=1e-12)
    assert np.isnan(spacing[0]).all() and np.isfinite(spacing).any()


def test_the_report_needs_only_the_recording(run, tmp_path):
    out, _, _ = run
    bare = tmp_path / "bare"
    shutil.copytree(out / RECORDING_DIR, bare / RECORDING_DIR)
    assert cli.main(["report", str(bare), "--robot", "1", "--no-animation"]) == 0
    names = sorted(p.name for p in (bare / REPORT_DIR).iterdir())
    assert names == sorted(["scene.png", "localisation_R1.png", "target_error.png", "cell_construction.png",
                            "formation_errors.png"])
    assert_real_image(mpimg.imread(bare / REPORT_DIR / "localisation_R1.png"), IMAGE_SIZES["localisation.png"],
                      "linear robot's localisation")


def test_the_report_command_refuses_a_folder_without_a_recording(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    assert "encircle report" in capsys.readouterr().err
