"""Run folders and pictures shared by the protocols: curve plot, morphology plots, run folder naming."""

from __future__ import annotations

import dataclasses
import datetime
import os
from pathlib import Path

import numpy as np


def new_run_dir(protocol: str, root="runs") -> Path:
    """A fresh folder ``runs/<protocol>-YYYYmmdd-HHMMSS[-n]``."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{protocol}-{stamp}"
    path, n = base, 1
    while path.exists():
        path = Path(f"{base}-{n}")
        n += 1
    path.mkdir(parents=True)
    return path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def plot_curve(path, displacement_m, force_N, title: str, annotations=(), reference=None, ylabel="force [N]", extra=None):
    """Force vs displacement (mm), with annotated points ``(label, x_m, y_N)`` and an optional reference curve."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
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
    ax.set_xlabel("displacement [mm]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def plot_morphology(path, film, frames, title: str, view=(0, 1), strain_max=None):
    """Panels of the film's bonds (intact only) coloured by strain, one per frame (the paper's Figs. 11-12, 16)."""
    from matplotlib.collections import LineCollection

    plt = _pyplot()
    frames = list(frames)
    if not frames:
        return
    a, b = view
    lo = np.min([f.node_pos_m.min(axis=0) for f in frames], axis=0)
    hi = np.max([f.node_pos_m.max(axis=0) for f in frames], axis=0)
    aspect = (hi[b] - lo[b] + 2e-3) / max(hi[a] - lo[a] + 2e-3, 1e-9)
    if aspect > 0.8:  # tall panels side by side
        panel_h = 5.0
        panel_w = float(np.clip(panel_h / aspect, 1.5, 5.0))
        fig, axes = plt.subplots(1, len(frames), figsize=(panel_w * len(frames) + 1.5, panel_h + 1.0), squeeze=False, layout="constrained")
        axes = axes[0, :]
    else:  # wide panels stacked
        panel_w = 7.5
        panel_h = float(np.clip(panel_w * aspect, 0.9, 6.0))
        fig, axes = plt.subplots(len(frames), 1, figsize=(panel_w + 1.5, panel_h * len(frames) + 0.9), squeeze=False, layout="constrained")
        axes = axes[:, 0]
    smax = strain_max
    if smax is None:
        vals = [f.bond_strain[f.bond_intact] for f in frames if f.bond_intact.any()]
        smax = float(max(np.percentile(v, 99) for v in vals)) if vals else 1.0
        smax = max(smax, 1e-3)
    lc = None
    for ax, f in zip(axes, frames):
        seg = f.node_pos_m[film.bond_nodes[f.bond_intact]][:, :, [a, b]] * 1e3
        lc = LineCollection(seg, cmap="viridis", linewidths=0.4)
        lc.set_array(np.clip(f.bond_strain[f.bond_intact], 0.0, smax))
        lc.set_clim(0.0, smax)
        ax.add_collection(lc)
        ax.set_xlim(lo[a] * 1e3 - 1, hi[a] * 1e3 + 1)
        ax.set_ylim(lo[b] * 1e3 - 1, hi[b] * 1e3 + 1)
        ax.set_aspect("equal")
        ax.set_title(f.label or f"elongation {100 * f.elongation:.0f}%", fontsize=8)
        ax.set_ylabel("xyz"[b] + " [mm]", fontsize=8)
        ax.set_xlabel("xyz"[a] + " [mm]", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=10)
    if lc is not None:
        cb = fig.colorbar(lc, ax=list(axes), shrink=0.8)
        cb.set_label("bond strain", fontsize=8)
    _save(fig, Path(path))
    plt.close(fig)


def pick_frames(frames, elongations, labels):
    """The kept frames closest to each target elongation, labelled."""
    out = []
    if not frames:
        return out
    el = np.array([f.elongation for f in frames])
    for target, label in zip(elongations, labels):
        out.append(dataclasses.replace(frames[int(np.argmin(np.abs(el - target)))], label=label))
    return out


def plot_broken_bonds(path, film, frames, title: str):
    """Broken bonds (red) on the film's rest configuration, one panel per frame: the tear path."""
    from matplotlib.collections import LineCollection

    plt = _pyplot()
    frames = list(frames)
    if not frames:
        return
    lo, hi = film.bounds_m
    aspect = (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-12)
    fig, axes = plt.subplots(1, len(frames), figsize=(3.2 * len(frames), 3.2 * aspect + 0.9), squeeze=False, layout="constrained")
    seg = film.node_pos_m[film.bond_nodes][:, :, :2] * 1e3
    for ax, f in zip(axes[0], frames):
        ax.add_collection(LineCollection(seg[f.bond_intact], colors="0.8", linewidths=0.2))
        ax.add_collection(LineCollection(seg[~f.bond_intact], colors="tab:red", linewidths=1.0))
        ax.set_xlim(lo[0] * 1e3 - 1, hi[0] * 1e3 + 1)
        ax.set_ylim(lo[1] * 1e3 - 1, hi[1] * 1e3 + 1)
        ax.set_aspect("equal")
        ax.set_title(f.label or f"elongation {100 * f.elongation:.0f}%", fontsize=8)
        ax.set_xlabel("x [mm]", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].set_ylabel("y [mm]", fontsize=8)
    fig.suptitle(title, fontsize=10)
    _save(fig, Path(path))
    plt.close(fig)
