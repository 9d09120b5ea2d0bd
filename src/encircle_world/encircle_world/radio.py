"""The range-limited radio: who hears whom this step (paper §II-A).

Two live robots i, j are linked iff their true distance is ≤ min(R_c,i, R_c,j), both ways (the
paper's bidirectional link). With ``packet_loss`` p > 0 each *directed* link (sender,
receiver) is independently down for the whole step with probability p, so a step's links may
be asymmetric. The loss randoms come from the single "radio" stream (entity 0) as one n×n
uniform matrix per step over the live ids in ascending order (row = sender, column =
receiver), drawn whatever the geometry, so a link's fate does not depend on the others. No
draw is made when p = 0. Failed robots (not in ``live_ids``) have no links.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
from encircle_msgs_py.records import LinkTable


def link_table(step: int, stamp_s: float, live_ids: Iterable[int], positions: Mapping[int, np.ndarray],
               comm_ranges: Mapping[int, float], packet_loss: float, rng: np.random.Generator) -> LinkTable:
    """Return the directed links of this step among the live robots."""
    ids = tuple(sorted(int(i) for i in live_ids))
    n = len(ids)
    if n == 0:
        return LinkTable(step=step, stamp_s=stamp_s, robot_ids=ids, links=frozenset())
    p = np.array([np.asarray(positions[i], dtype=float).reshape(2) for i in ids])
    rc = np.array([float(comm_ranges[i]) for i in ids])
    dist = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    linked = dist <= np.minimum(rc[:, None], rc[None, :])  # §II-A: symmetric range rule
    np.fill_diagonal(linked, False)
    if packet_loss > 0.0:
        linked &= rng.random((n, n)) >= packet_loss  # i.i.d. per directed link
    senders, receivers = np.nonzero(linked)
    links = frozenset((ids[s], ids[r]) for s, r in zip(senders, receivers, strict=True))
    return LinkTable(step=step, stamp_s=stamp_s, robot_ids=ids, links=links)
