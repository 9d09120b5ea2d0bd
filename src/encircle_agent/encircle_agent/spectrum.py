"""The largest eigenvalue of symmetric 2×2 covariances, in closed form.

Every coverage radius λ (eq. 10–12), every mode test on the target's covariance (Algorithm 1)
and every generator's pull asks for λmax of a 2×2 block, tens of thousands of times per run.
``numpy.linalg.eigvalsh`` pays a LAPACK call and its checks for each; for [[a, b], [b, d]]
the answer is (a + d)/2 + √(((a − d)/2)² + b²), which numpy evaluates over a whole stack at
once. The two agree to a few ulp (tests/agent/test_agent_cell.py checks them against each other).
"""

from __future__ import annotations

import math

import numpy as np


def largest_eigenvalue(covariance: np.ndarray) -> float:
    """Return λmax of one (2, 2) matrix, symmetrised first (plain floats: no array overhead)."""
    if type(covariance) is np.ndarray and covariance.dtype == np.float64 and covariance.shape == (2, 2):
        (a, b1), (b2, d) = covariance.tolist()  # the common case: no conversion, the same floats
    else:
        (a, b1), (b2, d) = np.asarray(covariance, dtype=float).reshape(2, 2).tolist()
    return 0.5 * (a + d) + math.hypot(0.5 * (a - d), 0.5 * (b1 + b2))


def largest_eigenvalues(covariance: np.ndarray) -> np.ndarray:
    """Return λmax of one (2, 2) or a stack (..., 2, 2) of matrices, symmetrised first."""
    c = np.asarray(covariance, dtype=float)
    a, d = c[..., 0, 0], c[..., 1, 1]
    b = 0.5 * (c[..., 0, 1] + c[..., 1, 0])
    return 0.5 * (a + d) + np.hypot(0.5 * (a - d), b)


def vector_norm(v: np.ndarray) -> float:
    """Return ``float(numpy.linalg.norm(v))`` of a vector by numpy's own steps (ravel, √(v·v)), without its dispatch."""
    x = np.asarray(v)
    if not issubclass(x.dtype.type, np.inexact) or x.dtype.kind == "c":
        return float(np.linalg.norm(x))
    x = x.ravel(order="K")
    return math.sqrt(x.dot(x))
