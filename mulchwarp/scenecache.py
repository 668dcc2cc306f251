"""The folder of prepared scenes (``MULCHWARP_CACHE_DIR``, default ``~/.cache/mulchwarp``): list it, prune it.

The soil protocols keep what they prepare once (a poured bed, a settled burial or fill) under a hash of their
inputs and of the code that made it (:func:`mulchwarp.soilbed.scene_key`), so a change of either makes a new
file and leaves the old one. Reading a prepared scene marks it used (its modification time,
:func:`mark_used`), and ``mulchwarp cache --unused-days N`` removes the ones not used for N days; ``--clear``
removes them all. Each is made again when a run needs it.

Only files of the names mulchwarp writes there are listed or removed: ``MULCHWARP_CACHE_DIR`` may point at a
folder that holds other files too.
"""

from __future__ import annotations

import dataclasses
import os
import re
import time
from pathlib import Path

from .errors import InputError

# file-name stem before the key -> what it is
KINDS = {
    "pickup": "pickup, prepared burial",
    "pickup_twin": "pickup, heavy-film twin (unused)",  # older versions left it after the preparation; never read again
    "pickup_base": "pickup, poured bin",
    "pullout": "pull-out, buried strip",
    "pullout_base": "pull-out, poured base",
    "repose": "repose, settled fill",
    "bench_bed": "tools/bench.py bed",
}
DAMPING_FILE = "restitution_damping.json"  # mulchwarp.soil.damping_from_restitution's solves
_SCENE = re.compile(r"^(?P<kind>[a-z_]+?)_(?P<key>[0-9a-f]+)\.npz$")
_UNFINISHED = re.compile(r"^\.(?P<name>.+)\.\d+\.tmp$")  # mulchwarp.jsonio.atomic_write_bytes' temporary files


def cache_dir() -> Path:
    """Where prepared scenes are kept: ``MULCHWARP_CACHE_DIR``, default ``~/.cache/mulchwarp``."""
    return Path(os.environ.get("MULCHWARP_CACHE_DIR", Path.home() / ".cache" / "mulchwarp"))


@dataclasses.dataclass(frozen=True)
class Entry:
    path: Path
    kind: str  # a KINDS key, "damping" or "unfinished"
    size_bytes: int
    last_used_s: float  # the modification time (epoch seconds)


def _ours(name: str) -> str | None:
    """The kind of a file mulchwarp writes in the cache folder, or None for anything else."""
    if name == DAMPING_FILE:
        return "damping"
    m = _SCENE.match(name)
    if m and m.group("kind") in KINDS:
        return m.group("kind")
    m = _UNFINISHED.match(name)
    if m and _ours(m.group("name")) is not None:
        return "unfinished"
    return None


def entries(folder=None) -> list[Entry]:
    """mulchwarp's files in the cache folder (default :func:`cache_dir`), oldest use first."""
    folder = Path(folder) if folder is not None else cache_dir()
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        kind = _ours(p.name)
        if kind is None or not p.is_file():
            continue
        st = p.stat()
        found.append(Entry(p, kind, st.st_size, st.st_mtime))
    return sorted(found, key=lambda e: (e.last_used_s, e.path.name))


def mark_used(path) -> None:
    """Set the modification time of ``path`` to now where it is a file of mulchwarp's in the cache folder (a read of a
    prepared scene: ``--unused-days`` counts from it); anything else, or a folder that cannot be written, is left."""
    path = Path(path)
    try:
        if _ours(path.name) is not None and path.resolve().parent == cache_dir().resolve():
            os.utime(path)
    except OSError:
        pass


def select(found: list[Entry], unused_days: float | None = None, clear: bool = False, now_s: float | None = None,
           name: str = "unused_days") -> list[Entry]:
    """The entries to remove: all with ``clear``; else those last used more than ``unused_days`` days ago (and unfinished
    writes older than a day: a write under way is never that old). ``name``: the parameter's name in the error."""
    if unused_days is not None and not (isinstance(unused_days, (int, float)) and 0 < unused_days < float("inf")):
        raise InputError(f"{name} must be a number of days > 0, got {unused_days!r}")
    if clear:
        return list(found)
    if unused_days is None:
        return []
    now_s = time.time() if now_s is None else now_s
    return [e for e in found if now_s - e.last_used_s > 86400.0 * (unused_days if e.kind != "unfinished" else min(unused_days, 1.0))]


def remove(chosen: list[Entry]) -> int:
    """Delete ``chosen``'s files (one gone already is skipped); returns the bytes freed."""
    freed = 0
    for e in chosen:
        try:
            e.path.unlink()
            freed += e.size_bytes
        except FileNotFoundError:
            pass
    return freed


def size_text(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0


def describe(found: list[Entry], folder) -> str:
    """The listing ``mulchwarp cache`` prints: per kind, the files, their size and their last use."""
    lines = [f"prepared scenes in {folder} (MULCHWARP_CACHE_DIR; default ~/.cache/mulchwarp):"]
    if not found:
        return lines[0] + " none"
    names = {**KINDS, "damping": "restitution damping solves", "unfinished": "unfinished writes (a killed save)"}
    width = max(len(names[k]) for k in {e.kind for e in found})
    lines.append(f"  {'what':<{width}}  files       size  last used")
    for kind in [*KINDS, "damping", "unfinished"]:
        mine = [e for e in found if e.kind == kind]
        if mine:
            last = time.strftime("%Y-%m-%d %H:%M", time.localtime(max(e.last_used_s for e in mine)))
            lines.append(f"  {names[kind]:<{width}}  {len(mine):5d}  {size_text(sum(e.size_bytes for e in mine)):>9}  {last}")
    lines.append(f"  {'total':<{width}}  {len(found):5d}  {size_text(sum(e.size_bytes for e in found)):>9}")
    lines.append("each is made again when a run needs it: `mulchwarp cache --unused-days N` removes those not used for N days, "
                 "`--clear` all of them")  # fmt: skip
    return "\n".join(lines)
