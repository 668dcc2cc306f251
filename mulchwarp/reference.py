"""Measured references (``--reference``): parsed and validated before any kernel runs, compared after the run.

A force-displacement curve for the protocols that pull, push or draw something (:func:`read_reference`); a heap's
surface profile for the angle-of-repose test (:func:`read_heap_profile`). A protocol names its reader
(:attr:`mulchwarp.protocols.Protocol.read_reference`).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from .errors import InputError


@dataclasses.dataclass(frozen=True)
class ReferenceCurve:
    """A measured force-displacement curve (``--reference``), validated on load.

    Attributes:
        path: the CSV file.
        displacement_m: (n,) increasing displacements [m].
        force_N: (n,) forces [N].
    """

    path: str
    displacement_m: np.ndarray
    force_N: np.ndarray


def read_reference(path) -> ReferenceCurve:
    """Parse and validate a reference CSV (columns displacement_m or displacement_mm, and force_N).

    Every problem is an InputError naming the file and the line: missing columns, no data
    rows, short rows, non-numeric, NaN or infinite values, binary or non-UTF-8 content.
    """
    d, f = read_columns(path, ("displacement_m", "displacement_mm"), ("force_N", None), rows_min=2)
    return ReferenceCurve(str(path), d, f)


@dataclasses.dataclass(frozen=True)
class HeapProfile:
    """A measured heap profile (the repose test's ``--reference``): the heap's surface height against the distance from
    its axis, as a laser scan or a photograph of a lifting-cylinder heap gives it.

    Attributes:
        path: the CSV file.
        radius_m: (n,) increasing distances from the heap's axis [m], >= 0.
        height_m: (n,) the surface's height above the plate there [m].
    """

    path: str
    radius_m: np.ndarray
    height_m: np.ndarray


HEAP_PROFILE_ROWS_MIN = 4  # a line is fitted to the flank: a crest, a toe and two points between, at the least


def read_heap_profile(path) -> HeapProfile:
    """Parse and validate a measured heap profile (columns radius_m or radius_mm, and height_m or height_mm), as
    :func:`read_reference` does a curve; radii must be >= 0 and the heap must stand somewhere (a height > 0)."""
    r, h = read_columns(path, ("radius_m", "radius_mm"), ("height_m", "height_mm"), rows_min=HEAP_PROFILE_ROWS_MIN)
    if r.min() < 0.0:
        raise InputError(f"reference file {path}: radius must be >= 0 (the distance from the heap's axis), got {r.min():g} m")
    if not h.max() > 0.0:
        raise InputError(f"reference file {path}: no height above 0: a heap profile needs its surface above the plate")
    return HeapProfile(str(path), r, h)


def read_columns(path, x: tuple, y: tuple, rows_min: int) -> tuple:
    """Two columns of a CSV, in SI and sorted by the first: ``x`` and ``y`` are (SI name, mm name or None), the mm
    column read and converted where the SI one is absent. At least ``rows_min`` data rows.

    Every problem is an InputError naming the file and the line: missing columns, no data rows, short rows,
    non-numeric, NaN or infinite values, binary or non-UTF-8 content.
    """
    import csv

    def wanted(names) -> str:
        return f"{names[0]} (or {names[1]})" if names[1] else names[0]

    need = f"{wanted(x)} and {wanted(y)}"
    p = Path(path)
    if not p.is_file():
        raise InputError(f"reference file {str(p)!r} does not exist (or is not a file)")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"reference file {p}: not a UTF-8 text CSV (undecodable byte at offset {exc.start})") from None
    if "\x00" in text:
        raise InputError(f"reference file {p}: binary content (NUL bytes); expected a text CSV")
    reader = csv.reader(text.splitlines())
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise InputError(f"reference file {p} is empty; expected a header with {need}") from None
    cols = []
    for names in (x, y):
        found = [n for n in names if n and n in header]
        if not found:
            raise InputError(f"reference file {p}, line 1: needs columns {need}; it has {header}")
        cols.append((header.index(found[0]), 1.0 if found[0] == names[0] else 1e-3))
    (xcol, xscale), (ycol, yscale) = cols
    xs, ys = [], []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) <= max(xcol, ycol):
            raise InputError(f"reference file {p}, line {lineno}: {len(row)} values, the header has {len(header)}")
        try:
            a, b = float(row[xcol]) * xscale, float(row[ycol]) * yscale
        except ValueError:
            raise InputError(f"reference file {p}, line {lineno}: non-numeric value in {row}") from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise InputError(f"reference file {p}, line {lineno}: NaN or infinite value in {row}")
        xs.append(a)
        ys.append(b)
    if len(xs) < rows_min:
        raise InputError(f"reference file {p}: needs at least {rows_min} data rows, found {len(xs)}")
    a, b = np.asarray(xs), np.asarray(ys)
    order = np.argsort(a, kind="stable")
    return a[order], b[order]


BREAK_FORCE_FRACTION = 0.05  # a curve has broken where its force last stands above this fraction of its peak


def break_elongation(displacement_m: np.ndarray, force_N: np.ndarray, gauge_length_m: float) -> float | None:
    """Elongation at break of a force-displacement curve: where the force last stands above 5 % of its peak."""
    if not force_N.size or not force_N.max() > 0:
        return None
    return float(displacement_m[np.flatnonzero(force_N >= BREAK_FORCE_FRACTION * force_N.max())[-1]] / gauge_length_m)


def curve_residuals(comparison: dict) -> dict:
    """A force curve's residuals for ``mulchwarp fit`` from :func:`compare_reference`'s result: the RMS force
    difference over the measured peak, and, for a curve that ends in a break, the difference of the elongations at
    break over the measured one. 1 where the run gives none (no common range, no break)."""
    rms, peak = comparison.get("rms_force_error_N"), comparison.get("peak_force_N")
    out = {"reference_curve": rms / max(peak, 1e-300) if rms is not None and peak is not None else 1.0}
    if "elongation_at_break" in comparison or not comparison:  # a curve that breaks (not a tine's draft)
        diff, measured = comparison.get("elongation_at_break_difference"), comparison.get("elongation_at_break")
        out["reference_break"] = diff / measured if diff is not None and measured else 1.0
    return out


def compare_reference(reference: ReferenceCurve, displacement_m: np.ndarray, force_N: np.ndarray, gauge_length_m: float,
                      sim_break_elongation=None, breaks: bool = True) -> dict:  # fmt: skip
    """Compare the run's curve with a measured one: peak, elongation at break, RMS force error.

    Both elongations at break come from their curves by the same rule (:func:`break_elongation`), so a run
    compared with its own curve differs by exactly 0. ``sim_break_elongation`` (the run's own measure: clamps
    separated, tear complete) is reported beside them. ``breaks=False``: a curve that does not end in a break (a
    tine's draft over its pass) gets no elongation at break.
    """
    rd, rf = reference.displacement_m, reference.force_N
    out = {
        "file": reference.path,
        "peak_force_N": float(rf.max()),
        "peak_force_difference_N": float(force_N.max() - rf.max()) if force_N.size else None,
    }
    if breaks:  # The measured film has broken where the force last stands above 5% of its peak.
        out["elongation_at_break"] = break_elongation(rd, rf, gauge_length_m)
    sim = break_elongation(np.asarray(displacement_m), np.asarray(force_N), gauge_length_m) if breaks else None
    if sim is not None and out["elongation_at_break"] is not None:
        out["simulated_elongation_at_break"] = sim  # by the same rule as the reference's
        out["elongation_at_break_difference"] = float(sim - out["elongation_at_break"])
    if sim_break_elongation is not None:
        out["simulated_separation_elongation"] = float(sim_break_elongation)
    if displacement_m.size:
        lo, hi = max(rd.min(), displacement_m.min()), min(rd.max(), displacement_m.max())
        if hi > lo:
            grid = np.linspace(lo, hi, 200)
            diff = np.interp(grid, displacement_m, force_N) - np.interp(grid, rd, rf)
            out["rms_force_error_N"] = float(np.sqrt(np.mean(diff**2)))
            out["common_displacement_range_m"] = [float(lo), float(hi)]
    return out
