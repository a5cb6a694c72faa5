"""Model state as bytes: a numpy ``.npz`` archive with a JSON header, loaded without pickle.

Layout: one ``.npz`` (written with ``numpy.savez``, read with ``allow_pickle=False``) whose entry
``__header__`` is the UTF-8 JSON header as a uint8 array and whose other entries are float64/int64
arrays. The header carries ``format`` (= :data:`FORMAT`), ``version`` (= :data:`VERSION`), ``model``
(the class name) and the model's options, hyperparameters and counters. JSON writes floats with
``repr``, so every float64 survives the round trip exactly.
"""

from __future__ import annotations

import io
import json
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from missiond.gp.hyperparameters import Hyperparameters

FORMAT = "missiond.gp.state"
VERSION = 1
_HEADER = "__header__"


def pack(model: str, header: dict[str, Any], arrays: dict[str, npt.NDArray[Any]]) -> bytes:
    """Serialise a model's header and arrays to bytes."""
    head = {"format": FORMAT, "version": VERSION, "model": model, **header}
    raw = np.frombuffer(json.dumps(head, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    buf = io.BytesIO()
    payload: dict[str, Any] = {_HEADER: raw, **arrays}
    cast(Any, np.savez)(buf, **payload)
    return buf.getvalue()


def unpack(blob: bytes, model: str | None = None) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]:
    """The header and arrays of ``blob``; ValueError if it is not a missiond.gp state (for ``model``)."""
    if not isinstance(blob, bytes | bytearray | memoryview):
        raise ValueError(f"state must be bytes; got {type(blob).__name__}")
    try:
        with np.load(io.BytesIO(bytes(blob)), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"not a missiond.gp state archive ({exc})") from exc
    if _HEADER not in arrays:
        raise ValueError("not a missiond.gp state archive (no header)")
    try:
        head = json.loads(arrays.pop(_HEADER).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"corrupt missiond.gp state header ({exc})") from exc
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise ValueError("not a missiond.gp state archive (wrong format tag)")
    if head.get("version") != VERSION:
        raise ValueError(
            f"unsupported missiond.gp state version {head.get('version')!r}; this reads {VERSION}"
        )
    if model is not None and head.get("model") != model:
        raise ValueError(f"state holds a {head.get('model')!r}, not a {model!r}")
    return head, arrays


def pack_lower(L: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The lower triangle of a square matrix, row by row (half the bytes)."""
    return np.ascontiguousarray(L[np.tril_indices(L.shape[0])])


def unpack_lower(v: npt.NDArray[np.float64], m: int) -> npt.NDArray[np.float64]:
    """The inverse of :func:`pack_lower`."""
    if v.shape != (m * (m + 1) // 2,):
        raise ValueError(f"packed triangle has {v.shape} entries, expected {m * (m + 1) // 2}")
    L = np.zeros((m, m), dtype=np.float64)
    L[np.tril_indices(m)] = v
    return L


def restore_keywords(head: dict[str, Any]) -> dict[str, Any]:
    """The constructor keywords every regressor writes into its state header, read back."""
    hyp = head["hyperparameters"]
    return {
        "hyperparameters": None if hyp is None else Hyperparameters.from_dict(hyp),
        "learn_hyperparameters": bool(head["learn_hyperparameters"]),
        "seed": int(head["seed"]),
    }
