"""Clip a convex polygon by half-planes: the closing disc ∩ the bisector half-planes of eq. 6.

Why by hand: GEOS's overlay is general (any polygons, holes, robust noding), and
``shapely.intersection_all`` of the 128-gon disc with a box per bisector took 0.4–0.7 ms a cell
in ``crowded`` (about 26 bisectors cross the disc), a quarter of a robot's step. A convex ring
cut by a line stays one convex ring whose outside vertices form one run, so each cut is a few
vectorised numpy operations (Sutherland–Hodgman for a convex subject), and a half-plane the
ring already lies in costs one column of a depth matrix.

The ring is the same region as GEOS's intersection: the vertices left are the ring's own,
the new ones are where the edges cross a line (q − m)·n = 0, computed from the line rather
than from the corners of a box standing for it, so they agree with GEOS's to rounding
(tests/agent/test_convex_clip.py holds GEOS as the reference). Where rounding makes the
outside vertices of a cut not one run (a vertex within an ulp of the line beside another),
``clip_ring`` returns None and the caller uses GEOS for that cell.
"""

from __future__ import annotations

import numpy as np


def clip_ring(ring: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray | None:
    """Return the open ring (V, 2) of ``ring`` ∩ {q : (q − points[k])·normals[k] ≤ 0 for every k}.

    ``ring``: an open convex ring (V, 2) (first vertex not repeated), either orientation, kept.
    ``normals``: unit outward normals (K, 2). An empty intersection gives a (0, 2) array;
    None when a cut is numerically ambiguous (see the module docstring).

    The half-planes are taken deepest first: the intersection does not depend on the order,
    and the deepest cut leaves most of the others with no vertex outside, so they cost nothing.
    Each is applied once: the points a cut adds lie on its line, and rounding may put them an
    ulp beyond it, which must not count as a new cut.
    """
    p = np.asarray(ring, dtype=float)
    offsets = np.einsum("kj,kj->k", points, normals)
    depth = p @ normals.T - offsets  # (V, K): each vertex's signed distance beyond each line
    planes = len(offsets)
    while True:
        deepest = int(np.argmax(depth))
        k = deepest % planes
        if not depth.flat[deepest] > 0.0:
            return p
        d = depth[:, k]
        out = d > 0.0
        flips = np.flatnonzero(out[1:] != out[:-1])  # i: vertex i and i + 1 on different sides
        size = len(p)
        if len(flips) == 0:
            return np.empty((0, 2))  # every vertex beyond the line
        if len(flips) == 1:  # one run each, one of them starting at vertex 0
            first_in, last_in = (int(flips[0]) + 1, size - 1) if out[0] else (0, int(flips[0]))
        elif len(flips) == 2:
            i, j = int(flips[0]), int(flips[1])
            first_in, last_in = (i + 1, j) if out[0] else (j + 1, i)  # else: the inside run wraps past 0
        else:
            return None  # two runs outside: rounding, or a ring that is not convex
        a, b = last_in, (last_in + 1) % size  # the edge that leaves the half-plane
        c, e = (first_in - 1) % size, first_in  # the edge that comes back into it
        # Each crossing from its inside end, so that a vertex on the line is kept exactly once.
        (ax, ay), (bx, by), (cx, cy), (ex, ey) = p[[a, b, c, e]].tolist()
        da, db, dc, de = d[[a, b, c, e]].tolist()
        added = []
        if da < 0.0:
            t = da / (da - db)
            added.append((ax + t * (bx - ax), ay + t * (by - ay)))
        if de < 0.0:
            t = de / (de - dc)
            added.append((ex + t * (cx - ex), ey + t * (cy - ey)))
        new = np.array(added).reshape(-1, 2)
        new_depth = new @ normals.T - offsets
        if first_in <= last_in:
            p = np.concatenate([p[first_in:last_in + 1], new])
            depth = np.concatenate([depth[first_in:last_in + 1], new_depth])
        else:
            p = np.concatenate([p[first_in:], p[:last_in + 1], new])
            depth = np.concatenate([depth[first_in:], depth[:last_in + 1], new_depth])
        if len(p) < 3:
            return np.empty((0, 2))
        # The points a cut added lie on its line, and rounding beyond it is no new cut: a line
        # done is moved to infinity, for the points kept and for those later cuts add.
        depth[:, k] = -np.inf
        offsets[k] = np.inf
