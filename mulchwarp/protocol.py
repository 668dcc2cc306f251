"""Shared machinery of the virtual test protocols (tensile, trouser tear).

A protocol is a :class:`ProtocolSpec`: a built model, the clamp that pulls and
the clamp that anchors (with their velocities), a gauge length, and optional
extra per-frame columns and stop rule. :func:`run_protocol` drives it:

* advances the solver in chunks between output frames (captured graphs),
* measures clamp forces, kinetic and elastic energy every frame,
* appends a row to ``curve.csv`` (flushed, so a partial file stays readable),
* writes USD frames (see :mod:`mulchwarp.usd`) and keeps frames for pictures,
* stops at separation (no intact bond path between the clamps) plus a short
  tail, at a maximum elongation, on divergence (with a message) or Ctrl-C,
* returns a :class:`ProtocolResult` from which the protocol writes its summary.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from .errors import DivergenceError, InputError
from .model import Control, Model, State
from .solver import Solver

log = logging.getLogger(__name__)

BASE_COLUMNS = ("time_s", "displacement_m", "elongation", "force_N")  # then force_fixed_clamp_N: the anchor clamp's force
STIFFNESS_WINDOW = (0.002, 0.02)  # elongation range of the initial-stiffness fit


@dataclasses.dataclass
class ProtocolSpec:
    """What a protocol run needs.

    Attributes:
        name: protocol name (for metadata).
        model, solver, control: built objects; the control's clamp velocities are set by run_protocol.
        pull_clamp, anchor_clamp: clamp names; the pull direction is v_pull - v_anchor.
        clamp_velocity_m_s: velocity of each clamp [m/s] (already including any speed-up).
        gauge_length_m: length the elongation refers to [m].
        dt_s: time step [s].
        max_elongation: stop when displacement / gauge length exceeds this.
        frame_count: target number of output frames up to ``max_elongation``.
        usd_every: write every n-th output frame to USD (and keep it for pictures); raised
            automatically so that a run to ``max_elongation`` stays within ``usd_budget_mb``.
        tail_elongation, tail_wave_transits: after separation keep running for this much more
            elongation, or this many elastic-wave transits of the gauge length, whichever is longer
            (so the pieces have time to spring back, or not).
        dense_until_elongation, dense_factor: below this elongation write CSV rows
            ``dense_factor`` times more often (for the initial-stiffness fit; not USD frames).
        columns: CSV columns after the base ones, with functions (FrameContext) -> float.
    """

    name: str
    model: Model
    solver: Solver
    control: Control
    pull_clamp: str
    anchor_clamp: str
    clamp_velocity_m_s: dict
    gauge_length_m: float
    dt_s: float
    max_elongation: float
    frame_count: int = 1000
    usd_every: int = 5
    usd_budget_mb: float = 100.0
    tail_elongation: float = 0.05
    tail_wave_transits: float = 50.0
    dense_until_elongation: float = 0.03
    dense_factor: int = 10
    columns: dict = dataclasses.field(default_factory=dict)

    @property
    def pull_direction(self) -> np.ndarray:
        rel = np.asarray(self.clamp_velocity_m_s[self.pull_clamp], float) - np.asarray(self.clamp_velocity_m_s[self.anchor_clamp], float)
        n = np.linalg.norm(rel)
        if n <= 0.0:
            raise InputError("the pull and anchor clamps must move relative to each other (nonzero speed)")
        return rel / n

    @property
    def separation_speed_m_s(self) -> float:
        rel = np.asarray(self.clamp_velocity_m_s[self.pull_clamp], float) - np.asarray(self.clamp_velocity_m_s[self.anchor_clamp], float)
        return float(np.linalg.norm(rel))


@dataclasses.dataclass
class FrameContext:
    """Passed to extra column functions: the state, its measurement and the frame's bond data."""

    spec: ProtocolSpec
    state: State
    measurement: object
    node_pos_m: np.ndarray
    bond_intact: np.ndarray


@dataclasses.dataclass
class Frame:
    """A kept frame (for pictures): positions, intact mask, bond strains."""

    index: int
    time_s: float
    elongation: float
    node_pos_m: np.ndarray
    bond_intact: np.ndarray
    bond_strain: np.ndarray
    label: str = ""


@dataclasses.dataclass
class ProtocolResult:
    """Everything a protocol needs to summarize a run."""

    status: str  # "separated", "max_elongation", "diverged", "interrupted"
    message: str
    columns: tuple
    rows: np.ndarray  # (frames, len(columns))
    frames: list
    steps: int
    wall_s: float
    first_break: dict | None
    separation_elongation: float | None
    final_bond_rest_length_m: np.ndarray

    def column(self, name: str) -> np.ndarray:
        return self.rows[:, self.columns.index(name)] if self.rows.size else np.zeros(0)


def usd_frames_within(model: Model, budget_mb: float) -> int:
    """How many USD frames fit in ``budget_mb``: per frame float32 points of the mesh, the nodes and
    two per bond (curves), and a float strain per bond."""
    bytes_per_frame = 12 * (2 * model.node_count + 2 * model.bond_count) + 4 * model.bond_count
    return max(2, int(budget_mb * 1e6 / bytes_per_frame))


def write_json_atomic(path, data) -> None:
    """Write JSON to ``path`` via a temporary file and rename (never a half-written file)."""
    from .usd import _json_default

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default, sort_keys=False) + "\n")
    os.replace(tmp, path)


def clamps_connected(model: Model, bond_intact: np.ndarray, a: str, b: str) -> bool:
    """True when an intact-bond path joins clamp ``a`` to clamp ``b``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    bonds = model.film.bond_nodes[bond_intact]
    n = model.node_count
    graph = coo_matrix((np.ones(len(bonds), dtype=np.int8), (bonds[:, 0], bonds[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return bool(np.intersect1d(labels[model.clamp_nodes[a]], labels[model.clamp_nodes[b]]).size)


def run_protocol(spec: ProtocolSpec, out_dir, usd_path=None, usd_metadata=None, progress: bool | None = None) -> ProtocolResult:
    """Run ``spec`` and write ``curve.csv`` (and the USD file if ``usd_path``) into ``out_dir``."""
    from .usd import UsdRunWriter

    model, solver, control, state = spec.model, spec.solver, spec.control, spec.model.state()
    dt = model.check_time_step(spec.dt_s)
    for name, v in spec.clamp_velocity_m_s.items():
        control.set_clamp_velocity(name, v)
    direction = spec.pull_direction
    speed = spec.separation_speed_m_s
    total_time = spec.max_elongation * spec.gauge_length_m / speed
    wave_speed = model.material.wave_speed_m_s / math.sqrt(model.mass_scale)
    tail_time_s = max(spec.tail_elongation * spec.gauge_length_m / speed, spec.tail_wave_transits * spec.gauge_length_m / wave_speed)
    total_steps = max(1, int(math.ceil(total_time / dt)))
    steps_per_frame = max(1, int(round(total_steps / max(1, spec.frame_count))))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    columns = [*BASE_COLUMNS, "force_fixed_clamp_N", "broken_bonds", *spec.columns.keys(), "kinetic_energy_J", "elastic_energy_J"]
    csv_path = out_dir / "curve.csv"
    usd_every = max(1, int(spec.usd_every), int(math.ceil(max(1, spec.frame_count) / usd_frames_within(model, spec.usd_budget_mb))))
    frame_time_s = steps_per_frame * dt * usd_every
    writer = UsdRunWriter(usd_path, model, 1.0 / frame_time_s, usd_metadata) if usd_path is not None else None
    rows: list = []
    frames: list = []
    status, message = "max_elongation", f"reached the maximum elongation {spec.max_elongation:g}"
    first_break = None
    separation_elongation = None
    broken_prev = 0
    stop_at_step = None
    show = sys.stderr.isatty() if progress is None else progress
    bar = None
    if show:
        from tqdm import tqdm

        bar = tqdm(total=total_steps, unit="step", unit_scale=True, desc=spec.name, leave=True)
    t_wall = time.perf_counter()
    frame = 0
    next_regular_step = 0
    with open(csv_path, "w", buffering=1) as csv:
        csv.write(",".join(columns) + "\n")
        try:
            while True:
                meas = solver.measure(state)
                pos_np = state.node_pos.numpy()
                broken_step = state.bond_broken_step.numpy()
                intact_np = broken_step < 0
                nbroken = int((~intact_np).sum())
                time_s = meas.time_s
                disp = speed * time_s
                elong = disp / spec.gauge_length_m
                force = float(np.dot(meas.clamp_force_N[spec.pull_clamp], direction))
                anchor_force = float(-np.dot(meas.clamp_force_N[spec.anchor_clamp], direction))
                row = [time_s, disp, elong, force, anchor_force, nbroken]
                ctx = FrameContext(spec, state, meas, pos_np, intact_np)
                row += [float(fn(ctx)) for fn in spec.columns.values()]
                row += [meas.kinetic_energy_J, meas.elastic_energy_J]
                rows.append(row)
                csv.write(",".join(f"{v:.9g}" if isinstance(v, float) else str(v) for v in row) + "\n")
                if nbroken and first_break is None:
                    first_break = _first_break(model, state, broken_step, dt)
                if nbroken != broken_prev and separation_elongation is None:
                    if not clamps_connected(model, intact_np, spec.pull_clamp, spec.anchor_clamp):
                        separation_elongation = elong
                        stop_at_step = meas.step + int(math.ceil(tail_time_s / dt))
                        status, message = "separated", f"the clamps separated at elongation {elong:.4g}"
                broken_prev = nbroken
                stopping = stop_at_step is not None and meas.step >= stop_at_step
                if meas.step >= next_regular_step or stopping:  # a regular output frame
                    if frame % usd_every == 0 or stopping:
                        strain = solver.last_bond_strain()
                        frames.append(Frame(frame, time_s, elong, pos_np.astype(np.float32), intact_np.copy(), strain))
                        if writer is not None:
                            offsets = {n: np.asarray(spec.clamp_velocity_m_s[n], float) * time_s for n in model.clamp_names}
                            writer.write_frame(time_s, pos_np, intact_np, strain, offsets)
                    frame += 1
                    next_regular_step += steps_per_frame
                if stopping or meas.step >= total_steps:
                    break
                n = next_regular_step - meas.step
                if elong < spec.dense_until_elongation:  # finer CSV rows for the initial stiffness fit
                    n = min(n, max(1, steps_per_frame // spec.dense_factor))
                if stop_at_step is not None:
                    n = min(n, max(1, stop_at_step - meas.step))
                solver.advance(state, control, dt, n)
                if bar is not None:
                    bar.update(n)
        except DivergenceError as exc:
            status, message = "diverged", str(exc)
            log.error("%s", exc)
        except KeyboardInterrupt:
            status, message = "interrupted", "stopped by the user (Ctrl-C); outputs hold the frames so far"
            log.warning("%s", message)
        finally:
            if bar is not None:
                bar.close()
            if writer is not None:
                writer.close()
    wall = time.perf_counter() - t_wall
    return ProtocolResult(
        status=status,
        message=message,
        columns=tuple(columns),
        rows=np.asarray(rows, dtype=np.float64),
        frames=frames,
        steps=state.step_count,
        wall_s=wall,
        first_break=first_break,
        separation_elongation=separation_elongation,
        final_bond_rest_length_m=state.bond_rest_length.numpy(),
    )


def _first_break(model: Model, state: State, broken_step: np.ndarray, dt: float) -> dict:
    """Where and when the first bond broke: rest midpoint normalized by the film's bounding box."""
    broken = np.flatnonzero(broken_step >= 0)
    first_step = broken_step[broken].min()
    candidates = broken[broken_step[broken] == first_step]
    force = state.bond_failure_force.numpy()
    b = int(candidates[np.argmax(force[candidates])])
    film = model.film
    mid = film.node_pos_m[film.bond_nodes[b]].mean(axis=0)
    lo, hi = film.bounds_m
    span = np.where(hi - lo > 0, hi - lo, 1.0)
    rel = (mid - lo) / span
    return {
        "bond": b,
        "step": int(first_step),
        "time_s": float(first_step * dt),
        "failure_force_N": float(force[b]),
        "rest_midpoint_m": mid.tolist(),
        "along": float(rel[0]),
        "across": float(rel[1]),
        "bonds_broken_that_step": int(candidates.size),
    }


def quasi_static_indicators(result: ProtocolResult, peak_force_N: float, warn_kinetic_ratio=0.05, warn_force_mismatch=0.05) -> dict:
    """Kinetic / elastic energy and clamp-force mismatch over the loaded part of the run (before the first break)."""
    ke = result.column("kinetic_energy_J")
    ee = result.column("elastic_energy_J")
    f = result.column("force_N")
    broken = result.column("broken_bonds")
    loaded = (ee > 0.01 * ee.max()) & (broken == 0) if ee.size and ee.max() > 0 else np.zeros(ke.shape, bool)
    out = {"frames_used": int(loaded.sum())}
    if loaded.any():
        ratio = ke[loaded] / ee[loaded]
        out["kinetic_to_elastic_max"] = float(ratio.max())
        out["kinetic_to_elastic_mean"] = float(ratio.mean())
        ff = result.column("force_fixed_clamp_N")
        mismatch = np.abs(f[loaded] - ff[loaded]) / max(abs(peak_force_N), 1e-300)
        out["clamp_force_mismatch_max"] = float(mismatch.max())
        out["clamp_force_mismatch_mean"] = float(mismatch.mean())
    # The small-strain window of the initial-stiffness fit, where a too fast start shows first.
    el = result.column("elongation")
    window = (el >= STIFFNESS_WINDOW[0]) & (el <= STIFFNESS_WINDOW[1]) & (broken == 0)
    if window.any():
        ff = result.column("force_fixed_clamp_N")
        scale = max(float(np.mean(np.abs(f[window]))), 1e-300)
        out["initial_window_clamp_force_mismatch"] = float(np.mean(np.abs(f[window] - ff[window])) / scale)
        out["initial_window_kinetic_to_elastic_max"] = float(np.max(ke[window] / np.maximum(ee[window], 1e-300)))
    warnings = []
    if out.get("initial_window_clamp_force_mismatch", 0.0) > 0.1:
        warnings.append(
            f"not quasi-static at small strain: the clamp forces differ by {100 * out['initial_window_clamp_force_mismatch']:.3g}% "
            "over the initial-stiffness window; lower the speed-up (the initial stiffness is unreliable)"
        )
    if out.get("kinetic_to_elastic_mean", 0.0) > warn_kinetic_ratio:
        warnings.append(
            f"not quasi-static: mean kinetic/elastic energy {out['kinetic_to_elastic_mean']:.3g} > {warn_kinetic_ratio}; lower the speed-up"
        )
    if out.get("clamp_force_mismatch_mean", 0.0) > warn_force_mismatch:
        warnings.append(
            f"not quasi-static: the clamp forces differ by {100 * out['clamp_force_mismatch_mean']:.3g}% of the peak on average; lower the speed-up"
        )
    out["quasi_static"] = not warnings
    out["warnings"] = warnings
    return out


def initial_stiffness(displacement_m: np.ndarray, force_N: np.ndarray, elongation: np.ndarray, lo=None, hi=None) -> float:
    """Least-squares slope dF/dl [N/m] over the small-strain window lo <= elongation <= hi (default 0.2-2 %)."""
    lo = STIFFNESS_WINDOW[0] if lo is None else lo
    hi = STIFFNESS_WINDOW[1] if hi is None else hi
    sel = (elongation >= lo) & (elongation <= hi)
    if sel.sum() < 3:
        sel = np.argsort(np.abs(elongation - hi))[:3]
    x, y = displacement_m[sel], force_N[sel]
    A = np.stack([x, np.ones_like(x)], axis=1)
    slope, _ = np.linalg.lstsq(A, y, rcond=None)[0]
    return float(slope)


def compare_reference(reference_csv, displacement_m: np.ndarray, force_N: np.ndarray, gauge_length_m: float, sim_break_elongation):
    """Read a measured curve (columns displacement_m or displacement_mm, force_N) and compare with the run."""
    path = Path(reference_csv)
    if not path.exists():
        raise InputError(f"reference file {str(path)!r} does not exist")
    import csv

    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        names = reader.fieldnames or []
        if "force_N" not in names or not ({"displacement_m", "displacement_mm"} & set(names)):
            raise InputError(f"reference CSV needs columns displacement_m (or displacement_mm) and force_N; it has {names}")
        data = list(reader)
    try:
        if "displacement_m" in names:
            rd = np.array([float(r["displacement_m"]) for r in data])
        else:
            rd = np.array([float(r["displacement_mm"]) for r in data]) * 1e-3
        rf = np.array([float(r["force_N"]) for r in data])
    except ValueError as exc:
        raise InputError(f"reference CSV {path}: non-numeric value ({exc})") from None
    order = np.argsort(rd)
    rd, rf = rd[order], rf[order]
    lo, hi = max(rd.min(), displacement_m.min()), min(rd.max(), displacement_m.max())
    out = {
        "file": str(path),
        "peak_force_N": float(rf.max()),
        "peak_force_difference_N": float(force_N.max() - rf.max()),
        # The measured film has broken where the force last stands above 5% of its peak.
        "elongation_at_break": float(rd[np.flatnonzero(rf >= 0.05 * rf.max())[-1]] / gauge_length_m),
    }
    if sim_break_elongation is not None:
        out["elongation_at_break_difference"] = float(sim_break_elongation - out["elongation_at_break"])
    if hi > lo:
        grid = np.linspace(lo, hi, 200)
        diff = np.interp(grid, displacement_m, force_N) - np.interp(grid, rd, rf)
        out["rms_force_error_N"] = float(np.sqrt(np.mean(diff**2)))
        out["common_displacement_range_m"] = [float(lo), float(hi)]
    return out, (rd, rf)


def common_summary(result: ProtocolResult, model: Model, peak_force_N: float, resolved: dict, out: Path) -> dict:
    """Summary fields every protocol reports: status, bond law, speed, device, quasi-static indicators, inputs."""
    import platform

    qs = quasi_static_indicators(result, peak_force_N)
    for w in qs["warnings"]:
        log.warning("%s", w)
    return {
        "status": result.status,
        "message": result.message,
        "bond_law": {**model.bond_law.parameters(), "compression": model.compression},
        "steps": result.steps,
        "wall_time_s": result.wall_s,
        "steps_per_second": result.steps / result.wall_s if result.wall_s > 0 else None,
        "node_steps_per_second": result.steps * model.node_count / result.wall_s if result.wall_s > 0 else None,
        "device": str(model.device),
        "machine": f"{platform.machine()} {platform.processor() or ''} ({os.cpu_count()} cores)".strip(),
        "quasi_static": qs,
        "inputs": resolved,
        "run_folder": str(out),
    }


@dataclasses.dataclass
class ProtocolSetup:
    """Everything a protocol's ``build`` makes: config, film, model, solver, control, spec."""

    config: object
    film: object
    model: Model
    solver: Solver
    control: Control
    spec: ProtocolSpec


def resolved_inputs(setup: ProtocolSetup, title: str) -> dict:
    """Every input of a run in SI, plus the derived numerics (dt, limits, counts)."""
    m, spec = setup.model, setup.spec
    return {
        "protocol": title,
        "config": dataclasses.asdict(setup.config),
        "bond_law": m.bond_law.parameters(),
        "dt_s": spec.dt_s,
        "stable_dt_s": setup.solver.stable_dt_s,
        "clamp_velocity_simulated_m_s": {k: list(v) for k, v in spec.clamp_velocity_m_s.items()},
        "node_count": m.node_count,
        "bond_count": m.bond_count,
        "facet_count": m.facet_count,
        "total_mass_kg": m.total_mass_kg,
    }


def run_and_report(setup: ProtocolSetup, title: str, summarize, write_pictures, out_dir=None, reference=None,
                   write_usd: bool = True, progress=None) -> dict:  # fmt: skip
    """Run a built protocol into a run folder: resolved config, curve, USD, summary, pictures."""
    from .outputs import new_run_dir

    name = setup.spec.name
    if reference is not None and not Path(reference).exists():
        raise InputError(f"reference file {str(reference)!r} does not exist")
    out = Path(out_dir) if out_dir is not None else new_run_dir(name)
    out.mkdir(parents=True, exist_ok=True)
    resolved = resolved_inputs(setup, title)
    write_json_atomic(out / "config.resolved.json", resolved)
    usd_path = out / f"{name}.usdc" if write_usd else None
    result = run_protocol(setup.spec, out, usd_path=usd_path, usd_metadata={"protocol": name, "inputs": resolved}, progress=progress)
    summary = summarize(setup, result, resolved, reference, out)
    write_json_atomic(out / "summary.json", summary)
    write_pictures(setup, result, summary, out)
    return summary


def load_result(run_dir) -> ProtocolResult:
    """A finished run folder back as a ProtocolResult: rows from curve.csv, kept frames from the USD file."""
    import csv

    from .usd import read_run_usd

    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    with open(run_dir / "curve.csv", newline="") as fh:
        reader = csv.reader(fh)
        columns = tuple(next(reader))
        rows = np.array([[float(v) for v in r] for r in reader], dtype=np.float64)
    run = read_run_usd(run_dir)
    t, e = rows[:, columns.index("time_s")], rows[:, columns.index("elongation")]
    frames = [
        Frame(k, float(ts), float(np.interp(ts, t, e)), run.node_pos_m[k], run.bond_intact[k], run.bond_strain[k])
        for k, ts in enumerate(run.time_s)
    ]
    return ProtocolResult(
        status=summary["status"],
        message=summary["message"],
        columns=columns,
        rows=rows,
        frames=frames,
        steps=int(summary["steps"]),
        wall_s=float(summary["wall_time_s"]),
        first_break=summary.get("first_break") or summary.get("first_break_position"),
        separation_elongation=summary.get("elongation_at_separation"),
        final_bond_rest_length_m=None,
    )


def replot(run_dir, build, config_cls, write_pictures) -> None:
    """Redraw a run folder's pictures from its files (config.resolved.json, curve.csv, summary.json, USD)."""
    from .config import config_from_dict

    run_dir = Path(run_dir)
    resolved = json.loads((run_dir / "config.resolved.json").read_text())
    setup = build(config_from_dict(config_cls, resolved["config"], source=str(run_dir / "config.resolved.json")))
    summary = json.loads((run_dir / "summary.json").read_text())
    write_pictures(setup, load_result(run_dir), summary, run_dir)
