"""A run's report, made from its recording alone: the paper's figures as PNGs and an animation.

``make_report(run_dir)`` reads ``<run>/recording/`` (``recording_reader.py``) and writes into
``<run>/report/`` (the plots as PNG, PDF or SVG, ``fmt``, at ``dpi``; ``.png`` below):

| file | what | paper |
|---|---|---|
| ``scene.png`` | true trajectories, obstacles, the formation circle; a zoom on the final formation with bodies, headings and cells | Fig. 1 |
| ``localisation_R<i>.png`` | robot i's EKF error in x, y (and θ) with its ±3σ band | Fig. 4 |
| ``target_error.png`` | every robot's target-estimation error ‖T̂ − T‖ over time | Fig. 5, top |
| ``cell_construction.png`` | one robot's cell: raw, after encumbrance, final | Fig. 6 |
| ``formation_errors.png`` | per robot distance to the circle and spacing error (eq. 23) over time | §V-E |
| ``animation.gif`` (``.mp4`` with ffmpeg) | robots (body, heading), cells, target, circle, obstacles | |

Everything comes from the recorded messages: the roster from the topic names, the time step
from the first truth stamp, body radii and the formation radius from the markers, extended
obstacles from the latched markers, dynamics from the estimates (a linear robot's yaw
variance is ``codecs.UNKNOWN_VARIANCE``, −1 in older recordings). Only the formation tolerance
ε is read from ``scenario.yaml`` when present (else R/2). Figures are drawn on Agg canvases (no
pyplot, no display) at the sizes of ``IMAGE_SIZES`` (pixels at ``BASE_DPI``; a PNG at ``dpi``
has ``image_size(name, dpi)`` pixels). Legends list only what is drawn.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from encircle_msgs_py.codecs import yaw_variance_unknown
from encircle_world.metrics import spacing_errors
from encircle_world.recording import RECORDING_DIR
from matplotlib import animation
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import Collection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch
from matplotlib.patches import Polygon as PolygonPatch
from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

from encircle_msgs_py import topics

from .recording_reader import is_cut_short, read_recording

Progress = Callable[[str, int, int], None]  # (what, done, total)

REPORT_DIR = "report"
BASE_DPI = 100  # IMAGE_SIZES are pixels at this resolution
DEFAULT_DPI = 200
FORMATS = ("png", "pdf", "svg")
ANIMATION_DPI = 80
IMAGE_SIZES = {  # file → (width, height) in pixels at BASE_DPI (the animation: at ANIMATION_DPI)
    "scene.png": (1400, 700),
    "localisation.png": (900, 800),
    "target_error.png": (1000, 500),
    "cell_construction.png": (1500, 600),
    "formation_errors.png": (1000, 800),
    "animation.gif": (1000, 500),
}
MAX_FRAMES = 120  # the animation is subsampled to at most this many frames
ANIMATION_FPS = 10
ZOOM_MARGIN_M = 6.0  # the zoom panels show R + this around the target
TARGET_MARKER = "*"
HEADING_LENGTH_FACTOR = 5.0  # a unicycle's heading segment is 5δ long (docs/original_implementation.md §10.4)
STAGE_TITLES = {"raw": "raw cell (Voronoi ∩ disc $R_s$, eq. 6)", "encumbrance": "after encumbrance (body δ, eq. 13)",
                "final": "final (uncertainty, motion, obstacles; eq. 10–14)"}


@dataclass
class RunData:
    """What a recording holds, as arrays indexed by step k = 0..T (NaN where nothing was recorded).

    Truth of index k is the state at t_k (``/world/truth`` stamped t_k, so k ≥ 1); a robot's
    outputs of index k answer step k (stamped t_k, k ≤ T − 1).
    """

    robot_ids: tuple[int, ...]
    dt_s: float
    times_s: np.ndarray  # (T+1,)
    robots_m: np.ndarray  # (T+1, N, 2) true
    headings_rad: np.ndarray  # (T+1, N) true, NaN for linear robots
    target_m: np.ndarray  # (T+1, 2) true
    obstacles_m: np.ndarray  # (T+1, M, 2) true punctual obstacles
    estimates_m: np.ndarray  # (T+1, N, 2)
    estimate_headings_rad: np.ndarray  # (T+1, N)
    estimate_sigma: np.ndarray  # (T+1, N, 3): σ_x, σ_y, σ_θ
    target_estimates_m: np.ndarray  # (T+1, N, 2)
    goals_m: np.ndarray  # (T+1, N, 2)
    modes: np.ndarray  # (T+1, N) str, "" where none
    cells: dict[tuple[int, int], np.ndarray]  # (k, robot) → (V, 2)
    stages: list[tuple[int, int, dict[str, np.ndarray]]]  # (k, robot, stage → (V, 2))
    radii_m: dict[int, float]
    unicycle: dict[int, bool]
    formation_radius_m: float
    tolerance_m: float
    extended_m: dict[int, np.ndarray] = field(default_factory=dict)
    moving_obstacles: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (M,)
    title: str = ""

    @property
    def steps(self) -> int:
        return len(self.times_s) - 1

    def column(self, robot_id: int) -> int:
        return self.robot_ids.index(robot_id)


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def _xy(points: Iterable) -> np.ndarray:
    return np.array([(p.x, p.y) for p in points], dtype=float).reshape(-1, 2)


def _open_ring(xy: np.ndarray) -> np.ndarray:
    return xy[:-1] if len(xy) > 1 and np.allclose(xy[0], xy[-1]) else xy


def load_run(run_dir: Path) -> RunData:
    """Read a run's recording into ``RunData`` (one pass over the file)."""
    run_dir = Path(run_dir)
    bag = run_dir / RECORDING_DIR
    if not (bag / "metadata.yaml").exists() and not any(bag.glob("*.mcap")):
        raise FileNotFoundError(f"{run_dir}: no recording ({RECORDING_DIR}/metadata.yaml) to make a report from")
    messages: dict[str, list[tuple[int, object]]] = {}
    for topic, stamp, msg in read_recording(run_dir):
        messages.setdefault(topic, []).append((stamp, msg))
    truth = sorted(messages.get(topics.WORLD_TRUTH, []), key=lambda m: m[0])
    if not truth:
        raise ValueError(f"{run_dir}: the recording holds no {topics.WORLD_TRUTH} message")
    ids = tuple(sorted({topics.robot_id_from_topic(t) for t in messages if topics.robot_id_from_topic(t)}))
    n = len(ids)
    dt_ns = truth[0][0]  # /world/truth is first stamped t_1 = dt
    dt_s = dt_ns / 1e9

    def step(stamp_ns: int) -> int:
        return round(stamp_ns / dt_ns)

    last = max(step(s) for msgs in messages.values() for s, _ in msgs)
    size = last + 1
    m_obst = len(truth[0][1].poses) - n - 1
    robots = np.full((size, n, 2), np.nan)
    headings = np.full((size, n), np.nan)
    target = np.full((size, 2), np.nan)
    obstacles = np.full((size, max(m_obst, 0), 2), np.nan)
    for stamp, msg in truth:
        k = step(stamp)
        xy = _xy(p.position for p in msg.poses)
        robots[k], target[k], obstacles[k] = xy[:n], xy[n], xy[n + 1:]
        headings[k] = [_yaw(p.orientation) for p in msg.poses[:n]]

    est = np.full((size, n, 2), np.nan)
    est_heading = np.full((size, n), np.nan)
    sigma = np.full((size, n, 3), np.nan)
    tgt = np.full((size, n, 2), np.nan)
    goals = np.full((size, n, 2), np.nan)
    modes = np.full((size, n), "", dtype=object)
    cells: dict[tuple[int, int], np.ndarray] = {}
    stages: list[tuple[int, int, dict[str, np.ndarray]]] = []
    unicycle = dict.fromkeys(ids, False)
    for c, i in enumerate(ids):
        for stamp, msg in messages.get(topics.estimate(i), []):
            k = step(stamp)
            p = msg.pose.pose
            cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
            est[k, c] = (p.position.x, p.position.y)
            sigma[k, c] = np.sqrt(np.clip([cov[0, 0], cov[1, 1], cov[5, 5]], 0.0, None))
            if yaw_variance_unknown(cov[5, 5]):  # a linear robot, no heading estimate
                sigma[k, c, 2] = np.nan
            else:
                unicycle[i] = True
                est_heading[k, c] = _yaw(p.orientation)
        for stamp, msg in messages.get(topics.target_estimate(i), []):
            p = msg.pose.pose.position
            tgt[step(stamp), c] = (p.x, p.y)
        for stamp, msg in messages.get(topics.goal(i), []):
            goals[step(stamp), c] = (msg.point.x, msg.point.y)
        for stamp, msg in messages.get(topics.mode(i), []):
            modes[step(stamp), c] = msg.data.split(":")[0]
        for stamp, msg in messages.get(topics.cell(i), []):
            cells[(step(stamp), i)] = _xy(msg.polygon.points)
        for stamp, msg in messages.get(topics.cell_stages(i), []):
            stages.append((step(stamp), i, {m.ns: _open_ring(_xy(m.points)) for m in msg.markers}))
    for c, i in enumerate(ids):
        if not unicycle[i]:
            headings[:, c] = np.nan

    radii = dict.fromkeys(ids, 0.3)
    formation_radius = math.nan
    extended: dict[int, np.ndarray] = {}
    moving = np.zeros(max(m_obst, 0), bool)
    for _, msg in messages.get(topics.WORLD_MARKERS, []):
        centre = None
        for m in msg.markers:
            if m.ns == "robots" and m.id in radii:
                radii[m.id] = m.scale.x / 2.0
            elif m.ns == "extended":
                extended[m.id] = _open_ring(_xy(m.points))
            elif m.ns == "target":
                centre = np.array([m.pose.position.x, m.pose.position.y])
        for m in msg.markers:
            if m.ns == "formation" and centre is not None and math.isnan(formation_radius) and m.points:
                formation_radius = float(np.mean(np.linalg.norm(_xy(m.points) - centre, axis=1)))
    if m_obst > 0:
        valid = obstacles[~np.isnan(obstacles[:, 0, 0])]
        moving = np.ptp(valid, axis=0).max(axis=1) > 1e-9 if len(valid) > 1 else moving
    formation_radius = 3.0 if math.isnan(formation_radius) else formation_radius
    tolerance, title = _scenario_extras(run_dir, formation_radius)
    if is_cut_short(run_dir):
        title += f" (cut short at step {last})"
    return RunData(ids, dt_s, np.arange(size) * dt_s, robots, headings, target, obstacles, est, est_heading, sigma,
                   tgt, goals, modes, cells, sorted(stages, key=lambda s: (s[0], s[1])), radii, unicycle,
                   formation_radius, tolerance, extended, moving, title)


def _scenario_extras(run_dir: Path, radius_m: float) -> tuple[float, str]:
    """Return ε and a title from ``scenario.yaml`` if the run folder has one (else R/2, the folder name)."""
    path = run_dir / "scenario.yaml"
    if path.exists():
        try:
            from encircle_msgs_py.scenario import load_scenario

            s = load_scenario(path)
            return s.formation.tolerance, f"{s.name}, seed {s.seed} ({s.noise.convention} noise)"
        except Exception:  # a report never fails on the scenario file: it needs only the recording
            pass
    return radius_m / 2.0, run_dir.name


# -- drawing helpers ------------------------------------------------------------------------------


def image_size(name: str, dpi: float) -> tuple[int, int]:
    """Return the pixel size of plot ``name`` (``localisation_R<i>.png`` as ``localisation.png``) at ``dpi``."""
    key = "localisation.png" if name.startswith("localisation_") else Path(name).stem + ".png"
    w, h = IMAGE_SIZES[key]
    return round(w * dpi / BASE_DPI), round(h * dpi / BASE_DPI)


def _figure(name: str, dpi: int = BASE_DPI, layout: str | None = "constrained") -> Figure:
    w, h = IMAGE_SIZES[name]
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path, dpi: float = DEFAULT_DPI) -> Path:
    fig.savefig(path, dpi=dpi, format=path.suffix.lstrip("."))
    return path


def _shown(artist) -> bool:
    """Whether an artist draws anything: a line with a finite point, a non-empty collection."""
    if not artist.get_visible():
        return False
    if isinstance(artist, Line2D) and artist.axes is not None:  # proxies (no axes) always show
        x, y = (np.asarray(a, dtype=float) for a in artist.get_data())
        return bool(np.any(np.isfinite(x) & np.isfinite(y)))
    if isinstance(artist, Collection):
        return any(len(p.vertices) for p in artist.get_paths())
    return True


def _legend(ax, extra: Iterable = (), **kwargs) -> None:
    """Draw a legend of what the axes show (and ``extra`` proxies), none for invisible lines."""
    handles, labels = ax.get_legend_handles_labels()
    kept = [(h, lab) for h, lab in zip(handles, labels, strict=True) if _shown(h)]
    kept += [(h, h.get_label()) for h in extra]
    if kept:
        ax.legend([h for h, _ in kept], [lab for _, lab in kept], **kwargs)


def _obstacle_proxies(run: RunData) -> list:
    """Return legend proxies for the obstacles the scene draws (only the kinds it has)."""
    out = []
    if run.obstacles_m.shape[1] and not run.moving_obstacles.all():
        out.append(Line2D([], [], ls="", marker="s", ms=6, color="black", label="point obstacle (static)"))
    if run.moving_obstacles.any():
        out.append(Line2D([], [], ls="-", lw=0.8, marker="s", ms=6, color="tab:blue",
                          label="point obstacle (random walk) and path"))
    if run.extended_m:
        out.append(Patch(facecolor="black", alpha=0.5, label="extended obstacle"))
    return out


def _colour(c: int):
    """Return robot column c's colour: tab10 without its red, which marks the target."""
    from matplotlib import colormaps

    palette = [colormaps["tab10"](n) for n in range(10) if n != 3]
    return palette[c % len(palette)]


def _draw_obstacles(ax, run: RunData, k: int | None) -> None:
    for xy in run.extended_m.values():
        ax.add_patch(PolygonPatch(xy, closed=True, facecolor="black", edgecolor="black", alpha=0.5))
    if run.obstacles_m.shape[1] and k is not None:
        xy = run.obstacles_m[k]
        colours = np.where(run.moving_obstacles, "tab:blue", "black")
        ax.scatter(xy[:, 0], xy[:, 1], marker="s", s=30, c=list(colours), zorder=3)


def _draw_formation(ax, run: RunData, k: int, with_cells: bool = True) -> None:
    """Draw bodies, headings, cells, goals, the target and the circle of step k."""
    centre = run.target_m[k]
    ax.add_patch(Circle(centre, run.formation_radius_m, fill=False, ls="--", color="tab:blue", lw=1.2))
    ax.plot(*centre, TARGET_MARKER, color="tab:red", mec="black", ms=12, zorder=4)
    for c, i in enumerate(run.robot_ids):
        colour = _colour(c)
        cell = run.cells.get((k, i))
        if with_cells and cell is not None and len(cell) >= 3:
            ax.add_patch(PolygonPatch(cell, closed=True, facecolor=colour, edgecolor=colour, alpha=0.25))
        p = run.robots_m[k, c]
        if np.isnan(p).any():
            continue
        ax.add_patch(Circle(p, run.radii_m[i], facecolor=colour, edgecolor="black", lw=0.8, zorder=3))
        h = run.headings_rad[k, c]
        if np.isfinite(h):
            tip = p + HEADING_LENGTH_FACTOR * run.radii_m[i] * np.array([math.cos(h), math.sin(h)])
            ax.plot([p[0], tip[0]], [p[1], tip[1]], color="black", lw=2, zorder=4)
        ax.annotate(f"R{i}", p, xytext=(4, 4), textcoords="offset points", fontsize=8)


def _first_truth(run: RunData) -> int:
    return int(np.flatnonzero(~np.isnan(run.target_m[:, 0]))[0])


def _last_truth(run: RunData) -> int:
    return int(np.flatnonzero(~np.isnan(run.target_m[:, 0]))[-1])


# -- the figures ----------------------------------------------------------------------------------


def plot_scene(run: RunData, path: Path, dpi: float = DEFAULT_DPI) -> Path:
    """Draw Fig. 1: the whole run's trajectories, and a zoom on the final formation."""
    return _save(scene_figure(run), path, dpi)


def scene_figure(run: RunData) -> Figure:
    """Return Fig. 1's figure (``plot_scene``)."""
    fig = _figure("scene.png")
    overview, zoom = fig.subplots(1, 2)
    last = _last_truth(run)
    overview.plot(run.target_m[:, 0], run.target_m[:, 1], "--", color="tab:red", lw=1.2, label="target")
    for c, i in enumerate(run.robot_ids):
        xy = run.robots_m[:, c]
        overview.plot(xy[:, 0], xy[:, 1], color=_colour(c), lw=1.2, label=f"R{i}"
                      + (" (unicycle)" if run.unicycle[i] else ""))
        start = xy[_first_truth(run)]
        overview.plot(*start, "o", mfc="none", color=_colour(c))
    for j in range(run.obstacles_m.shape[1]):
        if run.moving_obstacles[j]:
            overview.plot(run.obstacles_m[:, j, 0], run.obstacles_m[:, j, 1], color="tab:blue", lw=0.8, alpha=0.5)
    _draw_obstacles(overview, run, last)
    overview.add_patch(Circle(run.target_m[last], run.formation_radius_m, fill=False, ls="--", color="tab:blue"))
    overview.set_title(f"trajectories — {run.title}")
    proxies = [Line2D([], [], ls="", marker="o", mfc="none", color="grey", label="start"),
               Line2D([], [], ls="--", color="tab:blue", label=f"formation circle (R = {run.formation_radius_m:g} m)"),
               *_obstacle_proxies(run)]
    _legend(overview, proxies, loc="best", fontsize=8)
    _draw_formation(zoom, run, min(last, max(k for k, _ in run.cells) if run.cells else last))
    _draw_obstacles(zoom, run, last)
    _zoom(zoom, run.target_m[last], run.formation_radius_m + ZOOM_MARGIN_M)
    zoom.set_title(f"formation at t = {run.times_s[last]:.1f} s (bodies, headings, cells)")
    overview.set_aspect("equal", adjustable="datalim")
    zoom.set_aspect("equal", adjustable="box")
    for ax in (overview, zoom):
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.3)
    return fig


def _zoom(ax, centre: np.ndarray, half_m: float) -> None:
    ax.set_xlim(centre[0] - half_m, centre[0] + half_m)
    ax.set_ylim(centre[1] - half_m, centre[1] + half_m)


def plot_localisation(run: RunData, robot_id: int, path: Path, dpi: float = DEFAULT_DPI) -> Path:
    """Draw Fig. 4: robot ``robot_id``'s self-localisation error with its ±3σ band."""
    return _save(localisation_figure(run, robot_id), path, dpi)


def steady_limit(error: np.ndarray, band: np.ndarray) -> float | None:
    """Return a ± axis limit that shows the steady state: the second half of the samples, error and band.

    A heading starts unknown (errors up to π) and the EKF settles within seconds; an axis
    scaled to that transient flattens the rest of the run to a line. None with too few samples.
    """
    finite = np.flatnonzero(np.isfinite(error))
    if len(finite) < 4:
        return None
    tail = finite[len(finite) // 2:]
    values = np.concatenate([np.abs(error[tail]), band[tail][np.isfinite(band[tail])]])
    top = float(np.max(values)) * 1.5
    return top if top > 0 else None


def localisation_figure(run: RunData, robot_id: int) -> Figure:
    """Return Fig. 4's figure (``plot_localisation``)."""
    c = run.column(robot_id)
    axes_names = ["x [m]", "y [m]"] + (["θ [rad]"] if run.unicycle[robot_id] else [])
    fig = _figure("localisation.png")
    axes = fig.subplots(len(axes_names), 1, sharex=True)
    t = run.times_s
    err = run.estimates_m[:, c] - run.robots_m[:, c]
    errors = [err[:, 0], err[:, 1]]
    if run.unicycle[robot_id]:
        errors.append(np.angle(np.exp(1j * (run.estimate_headings_rad[:, c] - run.headings_rad[:, c]))))
    for n, (ax, e, label) in enumerate(zip(axes, errors, axes_names, strict=True)):
        band = 3.0 * run.estimate_sigma[:, c, n]
        ax.fill_between(t, -band, band, color="tab:blue", alpha=0.2, label="±3σ (EKF)")
        ax.plot(t, e, color="tab:blue", lw=1.0, label="error")
        ax.axhline(0.0, color="black", lw=0.5)
        ax.set_ylabel(f"error in {label}")
        ax.grid(True, alpha=0.3)
        if n == 2 and (limit := steady_limit(e, band)) is not None:
            ax.set_ylim(-limit, limit)
            if np.nanmax(np.abs(e)) > limit:
                ax.text(0.01, 0.95, "axis scaled to the steady state: the start-up transient is clipped",
                        transform=ax.transAxes, fontsize=7, va="top", color="grey")
    _legend(axes[0], loc="upper right", fontsize=8)
    axes[0].set_title(f"R{robot_id} self-localisation ({'unicycle' if run.unicycle[robot_id] else 'linear'}) "
                      f"— {run.title}")
    axes[-1].set_xlabel("t [s]")
    return fig


def plot_target_error(run: RunData, path: Path, dpi: float = DEFAULT_DPI) -> Path:
    """Draw Fig. 5 (top): every robot's target-estimation error over time."""
    return _save(target_error_figure(run), path, dpi)


def target_error_figure(run: RunData) -> Figure:
    """Return Fig. 5's (top) figure (``plot_target_error``)."""
    fig = _figure("target_error.png")
    ax = fig.subplots()
    err = np.linalg.norm(run.target_estimates_m - run.target_m[:, None, :], axis=2)  # (T+1, N)
    counts = np.sum(~np.isnan(err), axis=1)
    mean = np.where(counts > 0, np.nansum(err, axis=1) / np.maximum(counts, 1), np.nan)
    ax.plot(run.times_s, mean, color="grey", lw=4.0, alpha=0.5, label="team mean")
    for c, i in enumerate(run.robot_ids):
        ax.plot(run.times_s, err[:, c], color=_colour(c), lw=1.0, label=f"R{i}")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖T̂ − T‖ [m]")
    ax.set_title(f"target-estimation error — {run.title}")
    ax.grid(True, which="both", alpha=0.3)
    _legend(ax, loc="upper right", fontsize=8, ncols=2)
    return fig


def _area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def pick_stage(run: RunData, robot_id: int) -> tuple[int, int, dict[str, np.ndarray]] | None:
    """Return the recorded stages that show the construction best: the largest shrink raw → final.

    Prefers ``robot_id``'s records, then anyone's; None if nothing was recorded.
    """
    full = [s for s in run.stages if all(name in s[2] for name in STAGE_TITLES)]
    own = [s for s in full if s[1] == robot_id] or full
    if not own:
        return None

    def shrink(s) -> float:  # the encumbrance shrink counts most: it is the rarest to see
        raw, body, final = (_area(s[2][name]) for name in STAGE_TITLES)
        return ((raw - body) + 0.5 * (raw - final)) / raw if raw > 0 else 0.0

    return max(own, key=shrink)


def plot_cell_construction(run: RunData, robot_id: int, path: Path, dpi: float = DEFAULT_DPI) -> Path:
    """Draw Fig. 6: one robot's raw cell, the cell after encumbrance, the final cell."""
    fig = _figure("cell_construction.png")
    axes = fig.subplots(1, 3)
    picked = pick_stage(run, robot_id)
    if picked is None:
        for ax in axes:
            ax.text(0.5, 0.5, "no cell stages recorded", ha="center", va="center", transform=ax.transAxes)
        return _save(fig, path, dpi)
    k, i, stages = picked
    c = run.column(i)
    truth_k = k if not np.isnan(run.target_m[k, 0]) else min(k + 1, run.steps)
    raw = stages["raw"]
    shown = np.vstack([raw, run.target_m[truth_k][None]])  # the cell and the target
    shown = shown[~np.isnan(shown).any(axis=1)]
    lo, hi = shown.min(axis=0), shown.max(axis=0)
    centre, half = (lo + hi) / 2.0, max(hi - lo) / 2.0 + 1.0
    previous: list[np.ndarray] = []
    for ax, name in zip(axes, STAGE_TITLES, strict=True):
        xy = stages[name]
        ax.add_patch(PolygonPatch(xy, closed=True, facecolor=_colour(c), edgecolor=_colour(c), alpha=0.35, lw=1.5))
        for prev in previous:
            ax.add_patch(PolygonPatch(prev, closed=True, fill=False, ls="--", edgecolor="grey", lw=1.0))
        previous.append(xy)
        _draw_obstacles(ax, run, truth_k)
        for cc, j in enumerate(run.robot_ids):
            p = run.robots_m[truth_k, cc]
            if np.isnan(p).any():
                continue
            ax.add_patch(Circle(p, run.radii_m[j], facecolor=_colour(cc), edgecolor="black", lw=0.8, alpha=0.8))
            ax.annotate(f"R{j}", p, xytext=(4, 4), textcoords="offset points", fontsize=8)
        ax.plot(*run.estimates_m[k, c], "x", color="black", ms=8, label=f"R{i}'s estimate")
        ax.plot(*run.target_m[truth_k], TARGET_MARKER, color="tab:red", mec="black", ms=12, label="target")
        ax.set_title(f"{STAGE_TITLES[name]}\narea {_area(xy):.1f} m²", fontsize=10)
        _zoom(ax, centre, half)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    _legend(axes[0], [Patch(facecolor=_colour(c), alpha=0.35, label=f"R{i}'s cell"),
                      Patch(fill=False, ls="--", edgecolor="grey", label="the earlier stages"),
                      *_obstacle_proxies(run)], loc="lower left", fontsize=8)
    fig.suptitle(f"R{i}'s cell construction at t = {k * run.dt_s:.1f} s — {run.title}")
    return _save(fig, path, dpi)


def formation_errors(run: RunData) -> tuple[np.ndarray, np.ndarray]:
    """Return (distance to the circle ‖x − T‖ − R, spacing error of eq. 23), both (T+1, N), true positions."""
    dist = np.linalg.norm(run.robots_m - run.target_m[:, None, :], axis=2) - run.formation_radius_m
    spacing = np.full(dist.shape, np.nan)
    for k in np.flatnonzero(~np.isnan(run.target_m[:, 0])):
        _, spacing[k] = spacing_errors(run.robots_m[k], run.target_m[k], run.formation_radius_m, run.tolerance_m)
    return dist, spacing


def plot_formation_errors(run: RunData, path: Path, dpi: float = DEFAULT_DPI) -> Path:
    """Draw each robot's distance to the circle and spacing error over time."""
    return _save(formation_errors_figure(run), path, dpi)


def symlog_ticks(linthresh: float, extent: float, tolerance: float | None = None) -> list[float]:
    """Return readable ticks of a symlog axis: 0, ±ε, ±linthresh, then ±10, ±100, ... up to ``extent``."""
    ticks = {0.0, linthresh, -linthresh}
    if tolerance is not None and 0.2 * linthresh < tolerance < 0.8 * linthresh:
        ticks |= {tolerance, -tolerance}
    decade = 10.0 ** math.ceil(math.log10(linthresh * 1.5)) if linthresh > 0 else 10.0
    while decade <= max(extent, linthresh) * 1.0001:
        ticks |= {decade, -decade}
        decade *= 10.0
    return sorted(ticks)


def _plain_number(value: float, _position=None) -> str:
    return f"{value:g}".replace("-", "−")


def formation_errors_figure(run: RunData) -> Figure:
    """Return the formation errors' figure (``plot_formation_errors``)."""
    dist, spacing = formation_errors(run)
    fig = _figure("formation_errors.png")
    top, bottom = fig.subplots(2, 1, sharex=True)
    for c, i in enumerate(run.robot_ids):
        top.plot(run.times_s, dist[:, c], color=_colour(c), lw=1.0, label=f"R{i}")
        bottom.plot(run.times_s, spacing[:, c], color=_colour(c), lw=1.0, label=f"R{i}")
    top.axhspan(-run.tolerance_m, run.tolerance_m, color="tab:green", alpha=0.1, label="±ε")
    top.axhline(0.0, color="black", lw=0.5)
    top.set_yscale("symlog", linthresh=run.formation_radius_m)  # linear within ±R, the approach compressed
    extent = float(np.nanmax(np.abs(dist))) if np.isfinite(dist).any() else run.formation_radius_m
    top.yaxis.set_major_locator(FixedLocator(symlog_ticks(run.formation_radius_m, extent, run.tolerance_m)))
    top.yaxis.set_major_formatter(FuncFormatter(_plain_number))  # 30, not 3×10¹
    top.yaxis.set_minor_locator(NullLocator())
    top.set_ylabel("‖x − T‖ − R [m]")
    top.set_title(f"distance to the circle and spacing error (eq. 23) — {run.title}")
    bottom.axhline(0.0, color="black", lw=0.5)
    bottom.set_ylabel("(β − α) − (α − η) [rad]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    _legend(top, loc="upper right", fontsize=8, ncols=3)
    return fig


def make_animation(run: RunData, gif_path: Path, mp4_path: Path | None = None,
                   progress: Progress | None = None) -> list[Path]:
    """Animate the run: an overview with trails and a zoom following the target; GIF, and MP4 if asked."""
    fig, draw, frames = animation_figure(run)
    writers = [(animation.PillowWriter(fps=ANIMATION_FPS), gif_path)]
    if mp4_path is not None and shutil.which("ffmpeg"):
        writers.append((animation.FFMpegWriter(fps=ANIMATION_FPS), mp4_path))
    for writer, path in writers:  # the writer loop of FuncAnimation.save, without its extra draws
        with writer.saving(fig, path, ANIMATION_DPI):
            for n, k in enumerate(frames, start=1):
                draw(k)
                writer.grab_frame()
                if progress is not None:
                    progress(f"encoding {path.name}", n, len(frames))
    return [path for _, path in writers]


def animation_figure(run: RunData):
    """Return (figure, draw(k), frame steps) of the animation (``make_animation``)."""
    fig = _figure("animation.gif", ANIMATION_DPI, layout=None)  # a fixed layout: one draw per frame
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.1, top=0.9, wspace=0.2)
    overview, zoom = fig.subplots(1, 2)
    first, last = _first_truth(run), _last_truth(run)
    stride = max(1, math.ceil((last - first + 1) / MAX_FRAMES))
    frames = list(range(first, last + 1, stride))
    _zoom(overview, *_square_bounds(run))
    overview.plot(run.target_m[:, 0], run.target_m[:, 1], "--", color="tab:red", lw=0.6, alpha=0.5)
    for ax in (overview, zoom):
        for xy in run.extended_m.values():
            ax.add_patch(PolygonPatch(xy, closed=True, facecolor="black", alpha=0.5))
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    n = len(run.robot_ids)
    trails = [overview.plot([], [], color=_colour(c), lw=1.0)[0] for c in range(n)]
    dots = overview.scatter(np.zeros(n), np.zeros(n), c=[_colour(c) for c in range(n)], s=12, zorder=3)
    target_dot = overview.plot([], [], TARGET_MARKER, color="tab:red", mec="black", ms=8)[0]
    obstacle_dots = [ax.scatter([], [], marker="s", s=20, c="black", zorder=3) for ax in (overview, zoom)]
    circle = zoom.add_patch(Circle((0, 0), run.formation_radius_m, fill=False, ls="--", color="tab:blue"))
    target_zoom = zoom.plot([], [], TARGET_MARKER, color="tab:red", mec="black", ms=12, zorder=4)[0]
    bodies = [zoom.add_patch(Circle((0, 0), run.radii_m[i], facecolor=_colour(c), edgecolor="black", zorder=3))
              for c, i in enumerate(run.robot_ids)]
    headings = [zoom.plot([], [], color="black", lw=2, zorder=4)[0] for _ in range(n)]
    names = [zoom.text(0.0, 0.0, f"R{i}", fontsize=8, clip_on=True, zorder=5) for i in run.robot_ids]
    cells = [zoom.add_patch(PolygonPatch(np.zeros((3, 2)), closed=True, facecolor=_colour(c), edgecolor=_colour(c),
                                         alpha=0.25)) for c in range(n)]
    clock = fig.suptitle("")
    overview.set_title("the whole scene")
    zoom.set_title("zoom on the target: bodies, headings, cells")
    half = run.formation_radius_m + ZOOM_MARGIN_M

    def draw(k: int):
        centre = run.target_m[k]
        for c, i in enumerate(run.robot_ids):
            xy = run.robots_m[max(first, k - 200):k + 1, c]
            trails[c].set_data(xy[:, 0], xy[:, 1])
            p = run.robots_m[k, c]
            bodies[c].set_center(p)
            names[c].set_position(p + 0.4)
            h = run.headings_rad[k, c]
            if np.isfinite(h):
                tip = p + HEADING_LENGTH_FACTOR * run.radii_m[i] * np.array([math.cos(h), math.sin(h)])
                headings[c].set_data([p[0], tip[0]], [p[1], tip[1]])
            cell = _latest_cell(run, k, i)
            if cell is not None:
                cells[c].set_xy(cell)
            cells[c].set_visible(cell is not None)
        dots.set_offsets(run.robots_m[k])
        target_dot.set_data([centre[0]], [centre[1]])
        target_zoom.set_data([centre[0]], [centre[1]])
        circle.set_center(centre)
        if run.obstacles_m.shape[1]:
            for d in obstacle_dots:
                d.set_offsets(run.obstacles_m[k])
        _zoom(zoom, centre, half)
        clock.set_text(f"t = {run.times_s[k]:5.1f} s — {run.title}")

    return fig, draw, frames


def _square_bounds(run: RunData) -> tuple[np.ndarray, float]:
    """Return the centre and half-width of a square holding every body, path and obstacle, plus 3 m."""
    points = [run.robots_m.reshape(-1, 2), run.target_m, run.obstacles_m.reshape(-1, 2),
              *run.extended_m.values()]
    xy = np.vstack(points)
    xy = xy[~np.isnan(xy).any(axis=1)]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    return (lo + hi) / 2.0, float(max(hi - lo)) / 2.0 + 3.0


def _latest_cell(run: RunData, k: int, robot_id: int) -> np.ndarray | None:
    """Return the cell of step k, or of k − 1 (the last step has none), if it has 3 vertices or more."""
    for kk in (k, k - 1):
        cell = run.cells.get((kk, robot_id))
        if cell is not None and len(cell) >= 3:
            return cell
    return None


def default_robot(run: RunData) -> int:
    """Return the robot Fig. 4 shows by default: the first unicycle (the paper's R5), else the first robot."""
    return next((i for i in run.robot_ids if run.unicycle[i]), run.robot_ids[0])


def make_report(run_dir: Path, robot_id: int | None = None, with_animation: bool = True, fmt: str = "png",
                dpi: float = DEFAULT_DPI, progress: Progress | None = None) -> list[Path]:
    """Write every report file of a run into ``<run>/report/`` and return their paths.

    ``fmt``: the plots' format (``FORMATS``); ``dpi``: their resolution; ``progress(what, done,
    total)`` hears what is being read, drawn and encoded.
    """
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")
    if not 0 < dpi < math.inf:
        raise ValueError(f"dpi {dpi!r} is not a positive number")
    run_dir = Path(run_dir)
    if progress is not None:
        progress("reading the recording", 0, 1)
    run = load_run(run_dir)
    robot = default_robot(run) if robot_id is None else int(robot_id)
    if robot not in run.robot_ids:
        raise ValueError(f"robot {robot} is not in the recording (robots: {list(run.robot_ids)})")
    out = run_dir / REPORT_DIR
    out.mkdir(parents=True, exist_ok=True)
    plots = [
        (f"scene.{fmt}", lambda path: plot_scene(run, path, dpi)),
        (f"localisation_R{robot}.{fmt}", lambda path: plot_localisation(run, robot, path, dpi)),
        (f"target_error.{fmt}", lambda path: plot_target_error(run, path, dpi)),
        (f"cell_construction.{fmt}", lambda path: plot_cell_construction(run, robot, path, dpi)),
        (f"formation_errors.{fmt}", lambda path: plot_formation_errors(run, path, dpi)),
    ]
    written = []
    for name, plot in plots:
        if progress is not None:
            progress(f"drawing {name}", 0, 1)
        written.append(plot(out / name))
    if with_animation:
        written += make_animation(run, out / "animation.gif", out / "animation.mp4", progress)
    return written
