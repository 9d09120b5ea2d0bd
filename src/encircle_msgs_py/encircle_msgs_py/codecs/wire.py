"""What every codec shares: the bounds of plausible values, the ``Rejection`` and the guard that makes a
decoder total, the checks of numbers and covariances, and CDR serialisation.
"""

from __future__ import annotations

import array
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import wraps
from typing import Any, Literal, TypeVar

import numpy as np

MAX_ABS_M = 1.0e6  # plausible positions, velocities and vertices
MAX_ABS_COVARIANCE = 1.0e12  # m², rad², m·rad
MAX_ABS_INFORMATION = 1.0e12  # information blocks and vectors of the consensus
MAX_ENTITIES = 1000  # entities per consensus packet
MAX_STATUSES = 10_000  # detections per DiagnosticArray
MAX_VERTICES = 10_000  # points per boundary stretch, vertices per cell
MAX_ID = 2**31 - 1
MAX_TEXT = 1_000  # characters of a mode message
SYMMETRY_TOLERANCE = 1.0e-9  # relative to the largest entry of the matrix
DynamicsKind = Literal["linear", "unicycle"]


@dataclass(frozen=True)
class Rejection:
    """Why a received message was not turned into a record."""

    reason: str


class _Invalid(Exception):
    """Raised inside a decoder; turned into a ``Rejection`` by ``_guard``."""


R = TypeVar("R")


def _guard(what: str) -> Callable[[Callable[..., R]], Callable[..., R | Rejection]]:
    """Make a decoder total: every failure becomes a ``Rejection`` naming ``what``."""

    def wrap(decode: Callable[..., R]) -> Callable[..., R | Rejection]:
        @wraps(decode)
        def guarded(*args: object, **kwargs: object) -> R | Rejection:
            try:
                return decode(*args, **kwargs)
            except _Invalid as exc:
                return Rejection(f"{what}: {exc}")
            except Exception as exc:  # a wrong type or a broken field: never raise on receipt
                return Rejection(f"{what}: malformed message ({type(exc).__name__}: {str(exc)[:200]})")

        return guarded

    return wrap


def _int(value: object, what: str, low: int = 0, high: int = MAX_ID) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise _Invalid(f"{what} must be an integer, got {type(value).__name__}")
    if not low <= int(value) <= high:
        raise _Invalid(f"{what} = {value} is out of range [{low}, {high}]")
    return int(value)


def _type_name(cls: type) -> str:
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def _expect(msg: object, cls: type) -> None:
    if not isinstance(msg, cls):
        raise _Invalid(f"expected {_type_name(cls)}, got {type(msg).__module__}.{type(msg).__name__}")


def _real(value: object, what: str, limit: float = MAX_ABS_M) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _Invalid(f"{what} must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise _Invalid(f"{what} is not finite ({v})")
    if abs(v) >= limit:
        raise _Invalid(f"{what} = {v} is implausibly large (|value| ≥ {limit:g})")
    return v


def _floats(values: object, what: str, size: int | None = None, limit: float = MAX_ABS_M) -> np.ndarray:
    """Return a float64 copy of a numeric sequence, checked finite and bounded."""
    if isinstance(values, array.array) and values.typecode == "d":  # what rclpy delivers: no conversion
        arr = np.frombuffer(values, dtype=np.float64).copy()
    else:
        arr = np.array(values, copy=True)
        if arr.dtype.kind not in "fiu" or arr.ndim != 1:
            raise _Invalid(f"{what} must be a flat sequence of numbers")
        arr = arr.astype(np.float64)
    if size is not None and arr.size != size:
        raise _Invalid(f"{what} has {arr.size} values; expected {size}")
    if arr.size and not np.abs(arr).max() < limit:  # False for NaN too
        if not np.all(np.isfinite(arr)):
            raise _Invalid(f"{what} holds a non-finite value")
        raise _Invalid(f"{what} holds an implausibly large value (|value| ≥ {limit:g})")
    return arr


def _check_covariance(c: np.ndarray, what: str) -> np.ndarray:
    """Check that a covariance is finite, bounded, symmetric and positive semi-definite."""
    if not np.all(np.isfinite(c)):
        raise _Invalid(f"{what} holds a non-finite value")
    scale = float(np.max(np.abs(c))) if c.size else 0.0
    if scale >= MAX_ABS_COVARIANCE:
        raise _Invalid(f"{what} holds an implausibly large value (|value| ≥ {MAX_ABS_COVARIANCE:g})")
    tol = SYMMETRY_TOLERANCE * scale
    if np.max(np.abs(c - c.T)) > tol:
        raise _Invalid(f"{what} is not symmetric")
    if np.min(np.linalg.eigvalsh(c)) < -tol:
        raise _Invalid(f"{what} is not positive semi-definite")
    return c


def _pack_covariance(c: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """Return the flat 6×6 covariance with ``c`` on ``axes`` of (x, y, z, roll, pitch, yaw)."""
    c = np.asarray(c, dtype=np.float64)
    if c.shape != (len(axes), len(axes)):
        raise ValueError(f"covariance must be {len(axes)}×{len(axes)}, got shape {c.shape}")
    full = np.zeros((6, 6))
    full[np.ix_(axes, axes)] = c
    return full.ravel()


def _unpack_covariance(flat: object, axes: tuple[int, ...], what: str,
                       markers: Iterable[int] = ()) -> np.ndarray:
    """Return the block of ``axes`` of a flat 6×6 covariance; every other entry must be 0."""
    full = _floats(flat, what, 36, limit=MAX_ABS_COVARIANCE).reshape(6, 6)
    block = full[np.ix_(axes, axes)].copy()
    rest = full.copy()
    rest[np.ix_(axes, axes)] = 0.0
    for k in markers:
        rest[k, k] = 0.0
    if np.any(rest != 0.0):
        names = ("x", "y", "z", "roll", "pitch", "yaw")
        raise _Invalid(f"{what} has entries outside the {', '.join(names[a] for a in axes)} block")
    return _check_covariance(block, what)


def _cov2_values(c: np.ndarray) -> tuple[float, float, float]:
    c = np.asarray(c, dtype=np.float64)
    if c.shape != (2, 2):
        raise ValueError(f"covariance must be 2×2, got shape {c.shape}")
    return float(c[0, 0]), float(0.5 * (c[0, 1] + c[1, 0])), float(c[1, 1])


def serialize(msg: Any) -> bytes:
    """Return ``msg`` as CDR bytes, exactly as a ROS 2 publisher puts it on the wire (for recordings)."""
    from rclpy.serialization import serialize_message

    return serialize_message(msg)
