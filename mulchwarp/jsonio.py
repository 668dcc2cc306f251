"""Strict JSON (no Infinity / NaN, which standard parsers reject) written atomically."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np



def strict_json(obj):
    """``obj`` with every non-finite float replaced by None (JSON has no Infinity or NaN)."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return strict_json(dataclasses.asdict(obj))
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    return str(obj)


def dumps_strict(data) -> str:
    """JSON text that any standard parser accepts (no Infinity / NaN)."""
    return json.dumps(strict_json(data), indent=2, allow_nan=False)


def write_json_atomic(path, data) -> None:
    """Write strict JSON to ``path`` via a temporary file and rename (never a half-written file)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(dumps_strict(data) + "\n")
    os.replace(tmp, path)


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and rename (never a half-written file)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def is_number(v) -> bool:
    """An int or float, not a bool (a summary value a mean or a plot can take)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def read_npz(path, what: str, fmt: str, kind: str, arrays: bool = True) -> tuple:
    """(metadata, {name: array}) of an .npz file of ours with a JSON ``meta`` entry in format ``fmt``;
    InputError naming ``what`` ("checkpoint file", "soil bed file") when it is missing, unreadable (not a mulchwarp ``kind``)
    or another format. ``arrays=False``: the metadata alone (the arrays are not read; the dict is empty)."""
    import numpy as np

    from .errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            data = {k: z[k] for k in z.files if k != "meta"} if arrays else {}
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{what} {path}: not a mulchwarp {kind} ({type(exc).__name__}: {exc})") from None
    if meta.get("format") != fmt:
        raise InputError(f"{what} {path}: unknown format {meta.get('format')!r}")
    return meta, data
