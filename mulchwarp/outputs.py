"""Run folders and pictures shared by the protocols: curve plot, morphology plots, run folder naming."""

from __future__ import annotations

import dataclasses
import datetime
import os
from pathlib import Path

import numpy as np


def new_run_dir(protocol: str, root="runs") -> Path:
    """A fresh folder ``runs/<protocol>-YYYYmmdd-HHMMSS[-n]``, created atomically.

    ``mkdir`` without ``exist_ok`` is the claim: two runs started in the same second
    (even in two processes) get different folders.
    """
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{protocol}-{stamp}"
    Path(root).mkdir(parents=True, exist_ok=True)
    for n in range(10_000):
        path = base if n == 0 else Path(f"{base}-{n}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise OSError(f"could not create a new run folder next to {base}")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> None:
    """Save a matplotlib figure atomically (a temporary file renamed over ``path``)."""
    _save(fig, Path(path))


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def contact_warning(summary: dict) -> str | None:
    """One line for the pictures of a run whose contact check did not hold (:func:`mulchwarp.protocol.contact_check`:
    what passed through what, by how much), or None where it held or was not made."""
    check = summary.get("contact_check")
    if not isinstance(check, dict) or check.get("held", True):
        return None
    said = [str(w).split("; usually")[0] for w in check.get("warnings", [])] or ["the contact did not hold"]
    return "; ".join(said) + " (summary.json: contact_check)"


def mark_warning(fig, text: str | None) -> None:
    """``text`` in red along the bottom of ``fig`` (after its layout), or nothing where ``text`` is None."""
    if not text:
        return
    fig.subplots_adjust(bottom=fig.subplotpars.bottom + 0.05)
    fig.text(0.01, 0.01, text, color="tab:red", fontsize=7, ha="left", va="bottom", wrap=True)


def plot_curve(path, displacement_m, force_N, title: str, annotations=(), reference=None, ylabel="force [N]", extra=None,
               stress_axis=None, hlines=(), spans=(), warning=None):  # fmt: skip
    """Force vs displacement (mm), with annotated points ``(label, x_m, y_N)`` and an optional reference curve.

    ``stress_axis`` = (strain per m, MPa per N) adds a top strain [%] and a right nominal-stress
    [MPa] axis; ``hlines`` = [(label, y_N)] and ``spans`` = [(label, x0_m, x1_m)] mark levels and windows;
    ``warning``: a line in red under the plot (:func:`contact_warning`).
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    ax.plot(np.asarray(displacement_m) * 1e3, force_N, lw=1.2, label="mulchwarp")
    if extra is not None:
        for label, (x, y) in extra.items():
            ax.plot(np.asarray(x) * 1e3, y, lw=1.0, label=label)
    if reference is not None:
        rd, rf = reference
        ax.plot(np.asarray(rd) * 1e3, rf, "k--", lw=1.0, label="reference (measured)")
    for label, x, y in annotations:
        ax.plot([x * 1e3], [y], "o", ms=5)
        ax.annotate(label, (x * 1e3, y), textcoords="offset points", xytext=(6, 6), fontsize=8)
    for label, y in hlines:
        ax.axhline(y, color="tab:red", lw=1.0, ls=":", label=label)
    for label, x0, x1 in spans:
        ax.axvspan(x0 * 1e3, x1 * 1e3, color="tab:orange", alpha=0.12, label=label)
    ax.set_xlabel("displacement [mm]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if stress_axis is not None:
        per_m, mpa_per_n = stress_axis
        top = ax.secondary_xaxis("top", functions=(lambda x: x * 1e-3 * per_m * 100, lambda e: e / 100 / per_m * 1e3))
        top.set_xlabel("nominal strain [%]", fontsize=9)
        right = ax.secondary_yaxis("right", functions=(lambda f: f * mpa_per_n, lambda s: s / mpa_per_n))
        right.set_ylabel("nominal stress [MPa] (W x D)", fontsize=9)
    fig.tight_layout()
    mark_warning(fig, warning)
    _save(fig, Path(path))
    plt.close(fig)


def drawn_extent_m(film, frames) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) corners [m] of the nodes of intact bonds over all frames: what a morphology panel draws. A node
    whose bonds all broke (flung off at 100+ m/s by its last bond) is not drawn and sets no limit."""
    def drawn(f):
        nodes = film.bond_nodes[f.bond_intact].ravel() if f.bond_intact.any() else np.arange(len(f.node_pos_m))
        return f.node_pos_m[nodes]

    return np.min([drawn(f).min(axis=0) for f in frames], axis=0), np.max([drawn(f).max(axis=0) for f in frames], axis=0)


def draw_segments(ax, seg: np.ndarray, color, linewidth: float, **kw):
    """Draw (N, 2, 2) segments as one line broken by NaNs: one path instead of N (a LineCollection makes a Path
    per segment, 2-3 s for the tear specimen's 45k bonds in four panels; this is ~50 x faster)."""
    seg = np.asarray(seg, dtype=np.float64)
    if not len(seg):
        return None
    gap = np.full((len(seg), 1), np.nan)
    x = np.hstack([seg[:, :, 0], gap]).ravel()
    y = np.hstack([seg[:, :, 1], gap]).ravel()
    return ax.plot(x, y, color=color, lw=linewidth, solid_capstyle="butt", **kw)[0]


#: Colour levels of a bond-value picture: segments are drawn as one line per level (see draw_segments).
COLOUR_LEVELS = 64


def body_triangles(model) -> list:
    """Per body: its mesh triangles (T, 3, 3) [m] in the body frame as built, or None (a plane: not drawn)."""
    if model is None or model.bodies is None:
        return []
    out = []
    for b in model.bodies.bodies:
        mesh = getattr(b.shape, "mesh", None)
        out.append(None if mesh is None else np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)])
    return out


def posed_triangles(triangles, frame) -> list:
    """``triangles`` (from :func:`body_triangles`) posed as in ``frame`` (its body_matrix); None where not drawn."""
    if frame.body_matrix is None:
        return [None] * len(triangles)
    return [None if t is None else t @ frame.body_matrix[k][:3, :3].T + frame.body_matrix[k][:3, 3] for k, t in enumerate(triangles)]


def widen_to(lo: np.ndarray, hi: np.ndarray, points: np.ndarray, fraction: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) grown to hold ``points`` (N, 3), by at most ``fraction`` of the span on each side."""
    if not len(points):
        return lo, hi
    span = np.maximum(hi - lo, 1e-3)
    return (np.maximum(np.minimum(lo, points.min(axis=0)), lo - fraction * span),
            np.minimum(np.maximum(hi, points.max(axis=0)), hi + fraction * span))  # fmt: skip


SOIL_COLOUR, SOIL_EDGE, BODY_COLOUR = "#d8c8b0", "#a89070", "0.45"


def plot_morphology(path, film, frames, title: str, view=(0, 1), bond_load_per_strain=None, first_break_bond=None, model=None,
                    soil: bool = True, max_particles: int = 6000):  # fmt: skip
    """Panels of the film's intact bonds, one per frame (the paper's Figs. 11-12, 16).

    With ``model``, each panel also draws the scene around the film as it was at that frame: the bodies
    (their mesh triangles, posed; grey) and, if ``soil``, the soil particles (discs of their radius, at most
    ``max_particles`` of them, under the film); the panels then also hold the bodies and the soil within a
    quarter of the film's span on each side.

    Colour: with ``bond_load_per_strain`` (k L0 / F_max per bond), each bond's load as a
    fraction of its failure force (strain x that, clipped to [0, 1]: one fixed range for every
    run, and slack bonds at 0); else the bond strain on a range fixed by the last frame.
    Bonds are drawn in order of their value (in ``COLOUR_LEVELS`` levels), so loaded bonds are
    never hidden under slack ones. ``first_break_bond`` is marked (red cross) on the frames where it is still intact
    and others have not broken yet ("breaks first"). All panels share one scale.
    """
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    plt = _pyplot()
    frames = list(frames)
    if not frames:
        return
    a, b = view
    lo, hi = drawn_extent_m(film, frames)
    tris = body_triangles(model)
    soil_pick = radii = None
    if model is not None and soil and model.soil is not None and frames[0].soil_pos_m is not None:
        n = len(frames[0].soil_pos_m)
        soil_pick = np.sort(np.random.default_rng(0).choice(n, size=min(n, max_particles), replace=False))
        radii = model.soil.radius_np if len(model.soil.radius_np) == n else np.full(n, float(np.mean(model.soil.radius_np)))
    if tris or soil_pick is not None:
        base_lo, base_hi = lo, hi
        for f in frames:
            stuff = [t.reshape(-1, 3) for t in posed_triangles(tris, f) if t is not None]
            if soil_pick is not None and f.soil_pos_m is not None:
                stuff.append(f.soil_pos_m[soil_pick].astype(np.float64))
            if stuff:
                lo, hi = widen_to(lo, hi, np.concatenate(stuff))
        lo, hi = np.maximum(lo, base_lo - 0.25 * np.maximum(base_hi - base_lo, 1e-3)), np.minimum(hi, base_hi + 0.25 * np.maximum(base_hi - base_lo, 1e-3))
    width = float(hi[a] - lo[a]) + 2e-3
    height = float(hi[b] - lo[b]) + 2e-3
    aspect = height / max(width, 1e-9)
    if aspect > 0.8:  # tall panels side by side
        panel_h = 6.0
        panel_w = float(np.clip(panel_h / aspect, 2.0, 6.0))
        fig, axes = plt.subplots(1, len(frames), figsize=(panel_w * len(frames) + 1.2, panel_h + 0.9), squeeze=False, layout="constrained")
        axes = axes[0, :]
    else:  # wide panels stacked, each as tall as its data needs (at least 1.4 in)
        panel_w = 10.0
        panel_h = float(np.clip(panel_w * aspect, 1.4, 5.0))
        fig, axes = plt.subplots(len(frames), 1, figsize=(panel_w + 1.2, panel_h * len(frames) + 0.8), squeeze=False, layout="constrained")
        axes = axes[:, 0]
    if bond_load_per_strain is not None:
        vmax, label = 1.0, "bond load / failure load"
    else:
        last = frames[-1]
        vals = last.bond_strain[last.bond_intact] if last.bond_intact.any() else np.ones(1)
        vmax, label = max(float(np.percentile(np.clip(vals, 0, None), 99)), 1e-3), "bond strain"
    cmap = plt.get_cmap("viridis")
    for ax, f in zip(axes, frames):
        draw_scene(ax, f, view, tris, soil_pick, radii)
        idx = np.flatnonzero(f.bond_intact)
        value = f.bond_strain[idx].astype(np.float64)
        if bond_load_per_strain is not None:
            value = value * bond_load_per_strain[idx]
        value = np.clip(value, 0.0, vmax)
        level = np.minimum((value / vmax * COLOUR_LEVELS).astype(np.int64), COLOUR_LEVELS - 1)
        seg = f.node_pos_m[film.bond_nodes[idx]][:, :, [a, b]] * 1e3
        for k in np.unique(level):  # low values first: loaded bonds on top
            draw_segments(ax, seg[level == k], cmap((k + 0.5) / COLOUR_LEVELS), 0.6)
        if first_break_bond is not None and f.bond_intact.all() and f.elongation > 0.0:
            mid = f.node_pos_m[film.bond_nodes[first_break_bond]].mean(axis=0) * 1e3
            ax.plot([mid[a]], [mid[b]], "x", color="red", ms=10, mew=2.5, label="breaks first")
            ax.legend(fontsize=8, loc="upper right")
        ax.set_xlim(lo[a] * 1e3 - 1, hi[a] * 1e3 + 1)
        ax.set_ylim(lo[b] * 1e3 - 1, hi[b] * 1e3 + 1)
        ax.set_aspect("equal")
        ax.set_title(f.label or f"elongation {100 * f.elongation:.0f}%", fontsize=9)
        ax.set_ylabel("xyz"[b] + " [mm]", fontsize=9)
        ax.set_xlabel("xyz"[a] + " [mm]", fontsize=9)
        ax.tick_params(labelsize=8)
    fig.suptitle(title, fontsize=11)
    cb = fig.colorbar(ScalarMappable(Normalize(0.0, vmax), cmap), ax=list(axes), shrink=0.9)
    cb.set_label(label, fontsize=9)
    _save(fig, Path(path))
    plt.close(fig)


def draw_scene(ax, frame, view, triangles, soil_pick, radii) -> None:
    """The bodies (posed triangles) and the picked soil particles (discs) of ``frame`` on ``ax``, in mm, under the film."""
    from matplotlib.collections import EllipseCollection, PolyCollection

    a, b = view
    if soil_pick is not None and frame.soil_pos_m is not None:
        d_mm = 2e3 * radii[soil_pick]
        ax.add_collection(EllipseCollection(d_mm, d_mm, np.zeros_like(d_mm), units="xy", offsets=frame.soil_pos_m[soil_pick][:, [a, b]] * 1e3,
                                            offset_transform=ax.transData, facecolors=SOIL_COLOUR, edgecolors=SOIL_EDGE, linewidths=0.2,
                                            zorder=0.5))  # fmt: skip
    for t in posed_triangles(triangles, frame):
        if t is not None:
            ax.add_collection(PolyCollection(t[:, :, [a, b]] * 1e3, facecolors=BODY_COLOUR, edgecolors="none", alpha=0.7, zorder=0.8))


def pick_frames(frames, elongations, labels):
    """The kept frames closest to each target elongation, labelled."""
    out = []
    if not frames:
        return out
    el = np.array([f.elongation for f in frames])
    for target, label in zip(elongations, labels):
        out.append(dataclasses.replace(frames[int(np.argmin(np.abs(el - target)))], label=label))
    return out


def plot_broken_bonds(path, film, frames, title: str, slit=None):
    """Broken bonds (red) on the film's rest configuration, one panel per frame: the tear path."""
    plt = _pyplot()
    frames = list(frames)
    if not frames:
        return
    lo, hi = film.bounds_m
    aspect = (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-12)
    frames = [f for f in frames if (~f.bond_intact).any()] or frames[-1:]  # no empty panels
    fig, axes = plt.subplots(1, len(frames), figsize=(4.2 * len(frames), 4.2 * aspect + 1.1), squeeze=False, layout="constrained")
    seg = film.node_pos_m[film.bond_nodes][:, :, :2] * 1e3
    for ax, f in zip(axes[0], frames):
        draw_segments(ax, seg[f.bond_intact], "0.75", 0.3)
        draw_segments(ax, seg[~f.bond_intact], "tab:red", 1.4)
        if slit is not None:
            ax.plot([slit[0][0] * 1e3, slit[1][0] * 1e3], [slit[0][1] * 1e3, slit[1][1] * 1e3], color="k", lw=2.0, label="slit")
            ax.legend(fontsize=8, loc="lower right")
        ax.set_xlim(lo[0] * 1e3 - 1, hi[0] * 1e3 + 1)
        ax.set_ylim(lo[1] * 1e3 - 1, hi[1] * 1e3 + 1)
        ax.set_aspect("equal")
        ax.set_title(f.label or f"elongation {100 * f.elongation:.0f}%", fontsize=10)
        ax.set_xlabel("x [mm]", fontsize=10)
        ax.tick_params(labelsize=9)
    axes[0, 0].set_ylabel("y [mm]", fontsize=10)
    fig.suptitle(title, fontsize=10)
    _save(fig, Path(path))
    plt.close(fig)
