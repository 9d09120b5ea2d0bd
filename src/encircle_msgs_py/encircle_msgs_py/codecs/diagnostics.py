"""The DiagnosticArray pieces the detections, the link table and the receptions are built from:
key-value pairs, statuses, numbers and 2×2 covariances read back from text.
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from .wire import MAX_ABS_COVARIANCE, MAX_ABS_M, _check_covariance, _cov2_values, _Invalid, _real

_COV_KEYS = ("cov_xx", "cov_xy", "cov_yy")


def _kv(key: str, value: float) -> KeyValue:
    return KeyValue(key=key, value=repr(float(value)))


def _status(name: str, hardware_id: str, values: list[KeyValue]) -> DiagnosticStatus:
    return DiagnosticStatus(level=DiagnosticStatus.OK, name=name, message="", hardware_id=hardware_id,
                            values=values)


def _cov_kvs(c: np.ndarray) -> list[KeyValue]:
    return [_kv(k, v) for k, v in zip(_COV_KEYS, _cov2_values(c), strict=True)]


def _values(status: DiagnosticStatus, what: str) -> dict[str, str]:
    """Return a status's key/value pairs; keys must be unique strings."""
    out: dict[str, str] = {}
    for kv in status.values:
        if not isinstance(kv, KeyValue) or not isinstance(kv.key, str) or not isinstance(kv.value, str):
            raise _Invalid(f"{what}: values must be diagnostic_msgs/KeyValue strings")
        if kv.key in out:
            raise _Invalid(f"{what}: duplicate key {kv.key!r}")
        out[kv.key] = kv.value
    return out


def _number(values: dict[str, str], key: str, what: str, limit: float = MAX_ABS_M) -> float:
    text = values[key]
    if len(text) > 64:
        raise _Invalid(f"{what}.{key} is too long to be a number")
    try:
        v = float(text)
    except ValueError:
        raise _Invalid(f"{what}.{key} = {text!r} is not a number") from None
    return _real(v, f"{what}.{key}", limit)


def _cov2(values: dict[str, str], what: str) -> np.ndarray:
    xx, xy, yy = (_number(values, k, what, MAX_ABS_COVARIANCE) for k in _COV_KEYS)
    return _check_covariance(np.array([[xx, xy], [xy, yy]]), f"{what} covariance")
