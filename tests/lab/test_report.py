"""The report: every file is a real, non-blank image of its size, made from the recording alone."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("matplotlib")

from encircle_lab.harness_recording import run_recorded  # noqa: E402
from encircle_lab.report import (  # noqa: E402
    DEFAULT_DPI,
    IMAGE_SIZES,
    REPORT_DIR,
    animation_figure,
    formation_errors,
    formation_errors_figure,
    load_run,
    localisation_figure,
    make_report,
    pick_stage,
    plot_target_error,
    scene_figure,
    steady_limit,
    target_error_figure,
)
from encircle_msgs_py.scenario import load_scenario  # noqa: E402
from encircle_world.recording import RECORDING_DIR  # noqa: E402
from matplotlib import image as mpimg  # noqa: E402
from PIL import Image  # noqa: E402

from encircle_lab import cli  # noqa: E402
from encircle_lab import recording_reader as recording_module  # noqa: E402
from encircle_lab import report as report_module  # noqa: E402

pytestmark = pytest.mark.slow  # the module's fixture records a run and draws its whole report

SHORT = {"end": {"kind": "duration", "duration_s": 3.0}, "consensus": {"rounds": 3}}
PLOTS = ["scene.png", "localisation_R3.png", "target_error.png", "cell_construction.png", "formation_errors.png"]


FAST_DPI = 100  # the tests draw at half the default resolution: a quarter of the pixels to check


def expected_size(name: str, dpi: float = FAST_DPI) -> tuple[int, int]:
    w, h = IMAGE_SIZES["localisation.png" if name.startswith("localisation_") else name]
    return round(w * dpi / 100), round(h * dpi / 100)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("report_run")
    result = run_recorded(load_scenario("default", overrides=SHORT), out)
    heard: list[tuple[str, int, int]] = []
    files = make_report(out, dpi=FAST_DPI, progress=lambda what, done, total: heard.append((what, done, total)))
    return out, result, files, heard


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
    out, _, files, _ = run
    assert [f.name for f in files[:5]] == PLOTS
    assert {f.name for f in files} >= {*PLOTS, "animation.gif"}
    assert all(f.parent == out / REPORT_DIR for f in files)
    if shutil.which("ffmpeg"):
        assert (out / REPORT_DIR / "animation.mp4").stat().st_size > 0


@pytest.mark.parametrize("name", PLOTS)
def test_every_plot_is_a_real_image_of_the_expected_size(run, name):
    out, _, _, _ = run
    path = out / REPORT_DIR / name
    assert_real_image(mpimg.imread(path), expected_size(name), name)
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == expected_size(name)


def test_the_animation_is_a_gif_of_many_different_frames(run):
    out, _, _, _ = run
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
    out, result, _, _ = run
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
    out, result, _, _ = run
    data = load_run(out)
    dist, spacing = formation_errors(data)
    expected = np.linalg.norm(result.positions_m[1:] - result.target_m[1:, None], axis=2) - 3.0
    np.testing.assert_allclose(dist[1:], expected, atol=1e-12)
    assert np.isnan(spacing[0]).all() and np.isfinite(spacing).any()


def test_the_report_needs_only_the_recording(run, tmp_path):
    out, _, _, _ = run
    bare = tmp_path / "bare"
    shutil.copytree(out / RECORDING_DIR, bare / RECORDING_DIR)
    assert cli.main(["report", str(bare), "--robot", "1", "--no-animation", "--dpi", str(FAST_DPI)]) == 0
    names = sorted(p.name for p in (bare / REPORT_DIR).iterdir())
    assert names == sorted(["scene.png", "localisation_R1.png", "target_error.png", "cell_construction.png",
                            "formation_errors.png"])
    assert_real_image(mpimg.imread(bare / REPORT_DIR / "localisation_R1.png"), expected_size("localisation_R1.png"),
                      "linear robot's localisation")


def test_the_report_command_refuses_a_folder_without_a_recording(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    assert "encircle report" in capsys.readouterr().err


def test_the_report_says_what_it_draws_and_encodes(run):
    _, _, _, heard = run
    whats = [what for what, _, _ in heard]
    assert whats[0] == "reading the recording"
    assert [w for w in dict.fromkeys(whats) if w.startswith("drawing")] == [f"drawing {name}" for name in PLOTS]
    frames = [(done, total) for what, done, total in heard if what == "encoding animation.gif"]
    assert frames[0] == (1, 30) and frames[-1] == (30, 30)


def test_the_plots_are_written_as_svg_or_pdf_and_at_the_dpi(run, tmp_path):
    out, _, _, _ = run
    data = load_run(out)
    assert "<svg" in plot_target_error(data, tmp_path / "t.svg", dpi=50).read_text()[:1000]
    assert plot_target_error(data, tmp_path / "t.pdf", dpi=50).read_bytes()[:5] == b"%PDF-"
    with Image.open(plot_target_error(data, tmp_path / "t.png", dpi=50)) as im:
        assert im.size == expected_size("target_error.png", 50) == (500, 250)


def test_report_passes_format_and_dpi_and_refuses_a_bad_dpi(monkeypatch, tmp_path, capsys):
    seen = {}

    def fake_make_report(run_dir, **kwargs):
        seen.update(kwargs)
        return []

    monkeypatch.setattr(report_module, "make_report", fake_make_report)
    monkeypatch.setattr(recording_module, "cut_short_note", lambda run_dir: "")  # no recording here
    assert cli.main(["report", str(tmp_path), "--format", "svg", "--dpi", "72", "--quiet"]) == 0
    assert (seen["fmt"], seen["dpi"]) == ("svg", 72.0)
    assert cli.main(["report", str(tmp_path), "--quiet"]) == 0
    assert (seen["fmt"], seen["dpi"]) == ("png", DEFAULT_DPI) and DEFAULT_DPI == 200
    capsys.readouterr()
    with pytest.raises(SystemExit) as exited:
        cli.main(["report", str(tmp_path), "--dpi", "-3"])
    assert exited.value.code == 2 and "--dpi: '-3' is not a positive number" in capsys.readouterr().err
    with pytest.raises(ValueError, match="format 'gif'"):
        make_report(tmp_path, fmt="gif")


def _legend_labels(ax) -> list[str]:
    legend = ax.get_legend()
    return [t.get_text() for t in legend.get_texts()] if legend is not None else []


def test_the_scene_legend_lists_the_start_markers_and_every_kind_of_obstacle(run):
    out, _, _, _ = run
    labels = _legend_labels(scene_figure(load_run(out)).axes[0])
    assert {"start", "point obstacle (static)", "point obstacle (random walk) and path", "extended obstacle",
            "target"} <= set(labels)
    assert any(label.startswith("formation circle") for label in labels)


def test_no_legend_entry_for_a_line_that_draws_nothing(run):
    out, _, _, _ = run
    data = load_run(out)
    data.target_estimates_m[:, 0] = np.nan  # robot 1 never estimated the target
    labels = _legend_labels(target_error_figure(data).axes[0])
    assert "R1" not in labels and "R2" in labels
    data.robots_m[:, 1] = np.nan
    assert "R2" not in _legend_labels(formation_errors_figure(data).axes[0])


def test_the_heading_error_axis_is_scaled_to_the_steady_state(run):
    out, _, _, _ = run
    data = load_run(out)
    unicycle = next(i for i in data.robot_ids if data.unicycle[i])
    c = data.column(unicycle)
    data.estimate_headings_rad[:5, c] = data.headings_rad[:5, c] + 3.0  # a start-up transient of 3 rad
    heading_axis = localisation_figure(data, unicycle).axes[2]
    error = np.angle(np.exp(1j * (data.estimate_headings_rad[:, c] - data.headings_rad[:, c])))
    low, high = heading_axis.get_ylim()
    assert high < 1.0 and low == -high
    assert high >= np.nanmax(np.abs(error[len(error) // 2:]))  # the steady state is all in view
    assert steady_limit(np.array([np.nan] * 3), np.zeros(3)) is None


def test_the_symlog_axis_has_plain_number_ticks(run):
    out, _, _, _ = run
    top = formation_errors_figure(load_run(out)).axes[0]
    formatter = top.yaxis.get_major_formatter()
    labels = [formatter(v) for v in top.get_yticks()]
    assert "0" in labels and "3" in labels and "−3" in labels
    for label, v in zip(labels, top.get_yticks(), strict=True):
        assert len(label) <= 6 and float(label.replace("−", "-")) == pytest.approx(v, rel=1e-3), labels
    assert not top.yaxis.get_minorticklocs().size


def test_the_animation_has_axis_labels(run):
    out, _, _, _ = run
    fig, _, frames = animation_figure(load_run(out))
    assert len(frames) == 30
    for ax in fig.axes:
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")
