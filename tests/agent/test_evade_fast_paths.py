"""The evasion check's fast paths give the answers of the plain formulation (evade.py).

The cell test runs every candidate's first step through one vectorised GEOS call, and the
wall test asks GEOS only about the steps the triangle inequality cannot clear; both must answer
exactly as one segment at a time, every segment, would.
"""

import numpy as np
import shapely
from encircle_agent.evade import (
    EscapeSpace,
    EvadeParams,
    _candidates,
    _clear_of_what_it_knows,
    _first_step_in_cell,
)
from encircle_agent.planner import allclose, tolerant_cell
from shapely.geometry import LineString, Point, Polygon, box

from encircle_agent import evade

UNICYCLE = EvadeParams(unicycle=True, max_speed_mps=8.9, max_turn_rate_radps=1.3, dt_s=0.1, horizon_steps=10)
LINEAR = EvadeParams(unicycle=False, max_speed_mps=4.0, max_turn_rate_radps=0.0, dt_s=0.1, horizon_steps=10)
WALLS = shapely.union_all([LineString([(-3.0, 1.2), (4.0, 1.2)]), LineString([(2.0, -5.0), (2.0, 0.9), (2.6, 2.0)])])


def _first_step_one_by_one(cell: Polygon, x: np.ndarray, first: np.ndarray) -> np.ndarray:
    tolerant = tolerant_cell(cell)
    return np.array([tolerant.covers(Point(x) if allclose(end, x) else LineString([x, end])) for end in first])


def _walls_every_segment(x: np.ndarray, paths: np.ndarray, walls, contact: float) -> np.ndarray:
    k, h, _ = paths.shape
    least = min(contact, float(walls.distance(Point(x))))
    starts = np.concatenate([np.broadcast_to(x, (k, 1, 2)), paths[:, :-1, :]], axis=1)
    segments = shapely.linestrings(np.stack([starts, paths], axis=2).reshape(-1, 2, 2))
    return (shapely.distance(walls, segments) >= least - 1e-9).reshape(k, h)


def _robots(rng: np.random.Generator, n: int):
    for _ in range(n):
        x = np.array([rng.uniform(-1.0, 1.5), rng.uniform(-6.0, 1.1)])
        params = UNICYCLE if rng.random() < 0.5 else LINEAR
        lin, ang = _candidates(params)
        yield x, params, lin, ang, evade._paths(x, float(rng.uniform(-np.pi, np.pi)), lin, ang, params)


def test_the_vectorised_cell_test_answers_as_one_step_at_a_time():
    rng = np.random.default_rng(7)
    answers = []
    for x, _, _, _, paths in _robots(rng, 60):
        cell = Polygon(x + rng.uniform(0.05, 1.5) * np.array([[1, 0], [0.3, 1], [-1, 0.4], [-0.2, -1]]))
        first = paths[:, 0, :].copy()
        first[1] = x + 1e-9  # a step that does not move: the point x
        fast = _first_step_in_cell(cell, x, first)
        np.testing.assert_array_equal(fast, _first_step_one_by_one(cell, x, first))
        answers.append(fast)
    answers = np.concatenate(answers)
    assert answers.any() and not answers.all()  # the cases test both answers


def test_a_non_finite_step_is_not_in_the_cell_and_the_others_answer_as_one_at_a_time():
    # GEOS's own answer for a NaN segment depends on whether the polygon is prepared, so the
    # check gives one: not in the cell.
    x = np.zeros(2)
    first = np.array([[0.1, 0.0], [np.nan, 0.0], [0.0, 0.0], [3.0, 0.0], [np.inf, 0.0]])
    finite = np.isfinite(first).all(axis=1)
    cell = box(-1, -1, 1, 1)
    ok = _first_step_in_cell(cell, x, first)
    np.testing.assert_array_equal(ok[finite], _first_step_one_by_one(cell, x, first[finite]))
    assert not ok[~finite].any()
    assert not _first_step_in_cell(cell, np.array([np.nan, 0.0]), first).any()


def test_the_wall_test_by_the_triangle_inequality_answers_as_every_segment_would(monkeypatch):
    rng = np.random.default_rng(11)
    blocked, asked, steps = [], [], 0
    distance = shapely.distance

    def counted(a, b):
        asked.append(np.size(b))
        return distance(a, b)

    for x, _, _, _, paths in _robots(rng, 80):
        contact = float(rng.uniform(0.3, 1.4))
        space = EscapeSpace(np.zeros((0, 2)), np.zeros(0), np.zeros(0), WALLS, contact)
        with monkeypatch.context() as m:
            m.setattr(evade.shapely, "distance", counted)
            _, free = _clear_of_what_it_knows(x, paths, space)
        np.testing.assert_array_equal(free, _walls_every_segment(x, paths, WALLS, contact))
        blocked.append(~free)
        steps += free.size
    blocked = np.concatenate(blocked)
    assert blocked.any() and not blocked.all()
    assert 0 < sum(asked) < steps  # the bound cleared some steps, GEOS answered the others


def test_a_path_held_nowhere_is_the_path_itself():
    x = np.zeros(2)
    paths = np.arange(24, dtype=float).reshape(2, 6, 2)
    assert evade._held_paths(x, paths, np.ones((2, 6), dtype=bool)) is paths
    held = evade._held_paths(x, paths, np.array([[True] * 6, [True, True, False, True, True, True]]))
    np.testing.assert_array_equal(held[0], paths[0])
    np.testing.assert_array_equal(held[1, 2:], np.broadcast_to(paths[1, 1], (4, 2)))
