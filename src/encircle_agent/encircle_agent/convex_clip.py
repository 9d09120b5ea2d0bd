"""Clip a convex polygon by half-planes: the closing disc ∩ the bisector half-planes of eq. 6.

Why by hand: GEOS's overlay is general (any polygons, holes, robust noding) and costs about
40 µs per intersection with the 128-gon disc, so a cell with 15 bisectors spent ~0.6 ms in
``shapely.intersection_all``, a quarter of a robot's step. A convex ring cut by a line stays
one convex ring whose outside vertices form one run, so each cut is a few vectorised numpy
operations (Sutherland–Hodgman for a convex subject), and a half-plane the ring already lies
in costs one dot product.

The ring is the same region as GEOS's intersection: the vertices left are the disc's own
(bit for bit), the new ones are where the edges cross the bisector, computed from the line
(q − m)·n = 0 rather than from the corners of a box standing for it, so they agree with
GEOS's to rounding (tests/agent/test_convex_clip.py holds GEOS as the reference).
Where rounding makes the outside vertices of a cut not one run (a vertex within an ulp of
the line beside another), ``clip_ring`` returns None and the caller uses GEOS for that cell.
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
        inside = np.flatnonzero(d <= 0.0)
        if len(inside) == 0:
            return np.empty((0, 2))
        size = len(p)
        first_in, last_in = int(inside[0]), int(inside[-1])
        if last_in - first_in + 1 != len(inside):  # the inside run wraps past vertex 0
            outside = np.flatnonzero(d > 0.0)
            if outside[-1] - outside[0] + 1 != len(outside):
                return None  # two runs outside: rounding, or a ring that is not convex
            first_in, last_in = int(outside[-1]) + 1, int(outside[0]) - 1
        elif first_in == 0 and last_in == size - 1:
            return None  # every vertex in, yet one out: not a convex ring's pattern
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
        if first_in <= last_in:
            keep = slice(first_in, last_in + 1)
            p, depth = p[keep], depth[keep]
        else:
            p = np.concatenate([p[first_in:], p[:last_in + 1]])
            depth = np.concatenate([depth[first_in:], depth[:last_in + 1]])
        if added:
            new = np.array(added)
            p = np.concatenate([p, new])
            depth = np.concatenate([depth, new @ normals.T - offsets])
        if len(p) < 3:
            return np.empty((0, 2))
        # The points a cut added lie on its line, and rounding beyond it is no new cut: a line
        # done is moved to infinity, for the points kept and for those later cuts add.
        depth[:, k] = -np.inf
        offsets[k] = np.inf
