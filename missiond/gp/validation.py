"""Input checks: malformed input raises ValueError with a message that says what is wrong."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from missiond.gp._types import FloatArray


def _as_float(a: npt.ArrayLike, name: str) -> FloatArray:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric; could not convert it to float64 ({exc})") from exc
    return arr


def _finite(arr: FloatArray, name: str) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        where = np.argwhere(bad)[0].tolist()
        raise ValueError(f"{name} contains {int(bad.sum())} NaN/inf value(s), the first at index {where}")


def check_points(x: npt.ArrayLike, name: str = "x", allow_empty: bool = False) -> FloatArray:
    """``x`` as a contiguous float64 (n, 2) array of finite positions in metres."""
    arr = _as_float(x, name)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2) (easting, northing in metres); got {arr.shape}")
    if arr.shape[0] == 0 and not allow_empty:
        raise ValueError(f"{name} is empty: a batch needs at least one point")
    _finite(arr, name)
    return np.ascontiguousarray(arr)


def check_batch(x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """A validated training batch: x (n, 2) metres and y (n,), both finite, n >= 1."""
    xa = check_points(x, "x")
    ya = _as_float(y, "y")
    if ya.ndim == 2 and ya.shape[1] == 1:
        ya = ya[:, 0]
    if ya.ndim != 1:
        raise ValueError(f"y must have shape (n,); got {ya.shape}")
    if ya.shape[0] != xa.shape[0]:
        raise ValueError(f"x has {xa.shape[0]} points but y has {ya.shape[0]} values")
    _finite(ya, "y")
    return xa, np.ascontiguousarray(ya)


def check_inducing(z: npt.ArrayLike) -> FloatArray:
    """Fixed inducing inputs: (k, 2) finite metres, k >= 1, no two identical."""
    za = check_points(z, "inducing_points")
    if np.unique(za, axis=0).shape[0] != za.shape[0]:
        raise ValueError("inducing_points contains duplicated rows; each inducing input must be distinct")
    return za
