"""Calibration: ``mulchwarp fit SPEC.toml`` fits config parameters to a measured curve and/or scalar targets.

A fit spec::

    protocol = "tensile"
    reference = "real.csv"        # optional measured curve (displacement_mm|m, force_N), as --reference
    reference_weight = 1.0
    usd = false                   # the trials' USD files (default false)
    pictures = false              # every trial's pictures (default false: the best trial's are drawn at the end)

    [base]                        # the keys of --config
    width_mm = 20

    [parameters]                  # what is fitted: key = [low, high], in the key's unit as written
    yield_strain = [0.05, 0.5]
    hardening_ratio = [0.0, 0.3]

    [start]                       # optional start point (default: the middle of the bounds)
    yield_strain = 0.3

    [targets]                     # summary keys = measured values (a standard test report)
    modulus_MPa = 6.82
    elongation_at_break_percent = 183

    [weights]                     # per target (default 1)
    modulus_MPa = 2.0

    [optimizer]                   # scipy.optimize.differential_evolution
    maxiter = 20
    popsize = 6
    seed = 0
    tol = 0.001

The cost is the weighted sum of squared relative residuals: (value - target) / target for
each target, and for a reference curve the RMS force difference over the common range /
the measured peak plus the elongation-at-break difference / the measured one. Every
generation's candidates run in parallel on the Dask cluster of :mod:`mulchwarp.sweep`
(a LocalCluster by default); each candidate is a trial folder ``trials/trial-<hash>``, so a
rerun reuses what finished. Writes ``fitted.toml`` (runs with ``mulchwarp PROTOCOL
--config``), ``history.csv`` (every evaluation), ``fit.json`` (parameters, residuals) and
``fit.png`` (fitted vs measured curve and targets). The trials draw no pictures (drawing them took 87 % of a
small tensile trial's wall time); the best trial's are drawn when the fit ends.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from .errors import InputError, require_bool
from .jsonio import write_json_atomic
from .sweep import config_key, load_toml, make_client, run_trial, trial_finished

FIT_KEYS = {"protocol", "reference", "reference_weight", "base", "parameters", "start", "targets", "weights", "optimizer", "usd",
            "pictures"}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class FitSpec:
    protocol: str
    base: dict
    names: tuple
    bounds: tuple
    start: tuple
    targets: dict
    weights: dict
    reference: str | None
    reference_weight: float
    optimizer: dict
    source: str = "fit spec"
    write_usd: bool = False  # the trials' USD files
    write_pictures: bool = False  # every trial's pictures (the best trial's are drawn at the end either way)


def load_fit_spec(path, reference=None) -> FitSpec:
    """Read and validate a fit spec (bounds, start, targets; the base config is checked at the start and the bounds)."""
    from .config import config_from_dict
    from .protocols import get
    from .reference import read_reference

    data = load_toml(path, "fit spec")
    unknown = set(data) - FIT_KEYS
    if unknown:
        raise InputError(f"{path}: unknown keys {sorted(unknown)}; allowed: {sorted(FIT_KEYS)}")
    protocol = get(str(data.get("protocol", ""))).name if "protocol" in data else None
    if protocol is None:
        raise InputError(f"{path}: needs protocol = 'tensile' (or another protocol)")
    params = data.get("parameters", {})
    if not params:
        raise InputError(f"{path}: [parameters] needs at least one key = [low, high]")
    names, bounds = [], []
    for k, b in params.items():
        if not (isinstance(b, list) and len(b) == 2 and all(isinstance(x, (int, float)) for x in b) and b[0] < b[1]):
            raise InputError(f"{path}: parameters.{k} must be [low, high] with low < high, got {b!r}")
        names.append(k)
        bounds.append((float(b[0]), float(b[1])))
    start_in = data.get("start", {})
    bad = set(start_in) - set(names)
    if bad:
        raise InputError(f"{path}: start has keys that are not fitted: {sorted(bad)}")
    start = []
    for k, (lo, hi) in zip(names, bounds):
        v = float(start_in.get(k, 0.5 * (lo + hi)))
        if not lo <= v <= hi:
            raise InputError(f"{path}: start.{k} = {v:g} is outside its bounds [{lo:g}, {hi:g}]")
        start.append(v)
    targets = {k: float(v) for k, v in data.get("targets", {}).items()}
    for k, v in targets.items():
        if not math.isfinite(v) or v == 0.0:
            raise InputError(f"{path}: targets.{k} must be a finite non-zero number (residuals are relative), got {v!r}")
    weights = {k: float(data.get("weights", {}).get(k, 1.0)) for k in targets}
    bad = set(data.get("weights", {})) - set(targets)
    if bad:
        raise InputError(f"{path}: weights for keys that are not targets: {sorted(bad)}")
    ref = reference or data.get("reference")
    if ref is not None and get(protocol).read_reference is not None:  # the fit compares force-displacement curves
        raise InputError(f"{path}: a fit compares force-displacement curves, and {protocol}'s --reference is another kind of "
                         f"measurement; fit its summary's numbers as [targets] instead (e.g. angle_deg = 22)")  # fmt: skip
    if ref is not None:
        ref_path = Path(ref)
        if not ref_path.is_absolute() and reference is None:
            ref_path = Path(path).parent / ref_path
        read_reference(ref_path)  # validated now, before anything runs
        ref = str(ref_path.resolve())
    if not targets and ref is None:
        raise InputError(f"{path}: nothing to fit to: give [targets] and/or reference = 'measured.csv'")
    opt = {"maxiter": 20, "popsize": 6, "seed": 0, "tol": 1e-3, **data.get("optimizer", {})}
    bad = set(opt) - {"maxiter", "popsize", "seed", "tol", "mutation", "recombination"}
    if bad:
        raise InputError(f"{path}: unknown optimizer keys {sorted(bad)}")
    spec = FitSpec(protocol, dict(data.get("base", {})), tuple(names), tuple(bounds), tuple(start), targets, weights, ref,
                   float(data.get("reference_weight", 1.0)), opt, str(path), require_bool("usd", data.get("usd", False), path),
                   require_bool("pictures", data.get("pictures", False), path))  # fmt: skip
    cls = get(protocol).config_cls
    for corner in (spec.start, tuple(b[0] for b in bounds), tuple(b[1] for b in bounds)):
        config_from_dict(cls, trial_config(spec, corner), source=f"{path} (parameters {dict(zip(names, corner))})")
    return spec


def trial_config(spec: FitSpec, x) -> dict:
    return {**spec.base, **{k: float(v) for k, v in zip(spec.names, x)}}


def residuals(spec: FitSpec, summary: dict, folder: Path | None) -> dict:
    """Relative residuals of one evaluated candidate (weights applied), by name."""
    out = {}
    for k, target in spec.targets.items():
        v = summary.get(k)
        out[k] = spec.weights[k] * ((float(v) - target) / abs(target) if isinstance(v, (int, float)) and math.isfinite(v) else 1.0)
    if spec.reference is not None:
        from .reference import compare_reference, read_reference
        from .runfolder import read_curve

        ref = read_reference(spec.reference)
        if folder is not None and (folder / "curve.csv").exists():
            columns, rows = read_curve(folder)
            d, f = rows[:, columns.index("displacement_m")], rows[:, columns.index("force_N")]
            gauge = summary.get("inputs", {}).get("config", {}).get("length_m") or 1.0
            sep = summary.get("elongation_at_separation")
            cmp = compare_reference(ref, d, f, gauge, sep)
            rms = cmp.get("rms_force_error_N")
            out["reference_curve"] = spec.reference_weight * (rms / max(ref.force_N.max(), 1e-300) if rms is not None else 1.0)
            diff = cmp.get("elongation_at_break_difference")
            out["reference_break"] = spec.reference_weight * (diff / cmp["elongation_at_break"] if diff is not None else 1.0)
        else:
            out["reference_curve"] = out["reference_break"] = spec.reference_weight
    return out


def evaluate(spec: FitSpec, x, trials_dir: str) -> dict:
    """Run (or reuse) the trial of candidate ``x``; its cost and residuals. Runs on a Dask worker."""
    from .config import config_from_dict
    from .protocols import get

    config = trial_config(spec, x)
    cfg = config_from_dict(get(spec.protocol).config_cls, config, source="fit candidate")
    folder = Path(trials_dir) / f"trial-{config_key(spec.protocol, cfg)}"
    summary = trial_finished(folder)
    status = summary["status"] if summary else None
    if summary is None:
        r = run_trial(spec.protocol, config, str(folder), write_usd=spec.write_usd, pictures=spec.write_pictures)
        summary, status = r["summary"], r["status"]
    res = residuals(spec, summary or {}, folder) if status not in ("failed",) else {k: 10.0 for k in spec.targets}
    cost = float(sum(v * v for v in res.values())) if res else 1e9
    return {"x": [float(v) for v in x], "cost": cost, "status": status, "residuals": res, "folder": folder.name}


def run_fit(spec: FitSpec, out_dir, scheduler: str | None = None, workers: int | None = None, client=None) -> dict:
    """Differential evolution over the bounds from the start point, candidates evaluated in parallel on Dask."""
    from scipy.optimize import differential_evolution

    out = Path(out_dir)
    trials = out / "trials"
    trials.mkdir(parents=True, exist_ok=True)
    history: list = []
    own = None
    if client is None:
        client, own = make_client(scheduler, workers)
    t0 = time.perf_counter()

    def parallel_map(_func, xs):
        xs = [np.asarray(x, dtype=float) for x in xs]
        futures = client.map(evaluate, [spec] * len(xs), xs, [str(trials.resolve())] * len(xs), pure=False)
        records = client.gather(futures)
        history.extend(records)
        best = min(r["cost"] for r in history)
        print(f"fit: {len(history)} evaluations, best cost {best:.4g}, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        _write_history(out / "history.csv", spec, history)
        return [r["cost"] for r in records]

    def cost(x):  # only for scipy's bookkeeping; every evaluation goes through parallel_map
        return parallel_map(None, [x])[0]

    opt = spec.optimizer
    try:
        res = differential_evolution(cost, bounds=list(spec.bounds), x0=np.asarray(spec.start), maxiter=int(opt["maxiter"]),
                                     popsize=int(opt["popsize"]), seed=int(opt["seed"]), tol=float(opt["tol"]),
                                     mutation=opt.get("mutation", (0.5, 1.0)), recombination=float(opt.get("recombination", 0.7)),
                                     polish=False, updating="deferred", workers=parallel_map, init="latinhypercube")  # fmt: skip
    finally:
        if own is not None:
            client.close()
            own.close()
    best = min(history, key=lambda r: r["cost"])
    fitted = dict(zip(spec.names, best["x"]))
    write_fitted_toml(out / "fitted.toml", spec, fitted)
    summary = trial_finished(trials / best["folder"]) or {}
    if summary.get("pictures"):  # drawn without pictures: the best trial gets its own
        from .protocols import replot

        try:
            replot(trials / best["folder"])
        except Exception as exc:  # noqa: BLE001 - the fit's result stands without the pictures
            print(f"fit: could not draw the best trial's pictures ({type(exc).__name__}: {exc}); `mulchwarp replot "
                  f"{trials / best['folder']}` draws them", file=sys.stderr, flush=True)  # fmt: skip
    report = {
        "protocol": spec.protocol,
        "parameters": fitted,
        "start": dict(zip(spec.names, spec.start)),
        "bounds": dict(zip(spec.names, spec.bounds)),
        "cost": best["cost"],
        "residuals": best["residuals"],
        "targets": {k: {"target": v, "fitted": summary.get(k)} for k, v in spec.targets.items()},
        "evaluations": len(history),
        "generations": int(res.nit),
        "optimizer": {"method": "scipy.optimize.differential_evolution", **opt, "message": str(res.message)},
        "wall_s": time.perf_counter() - t0,
        "best_trial": best["folder"],
    }
    write_json_atomic(out / "fit.json", report)
    plot_fit(out / "fit.png", spec, trials / best["folder"], summary)
    lines = [f"fit of {spec.protocol}: {len(history)} evaluations in {report['wall_s']:.0f} s, cost {best['cost']:.4g}"]
    lines += [f"  {k} = {v:.6g} (start {s:.6g})" for (k, v), s in zip(fitted.items(), spec.start)]
    lines += [f"  {k}: target {v['target']:.6g}, fitted {v['fitted'] if v['fitted'] is None else format(v['fitted'], '.6g')}"
              for k, v in report["targets"].items()]  # fmt: skip
    report["text"] = "\n".join(lines)
    return report


def _write_history(path: Path, spec: FitSpec, history: list) -> None:
    keys = sorted({k for r in history for k in r["residuals"]})
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["evaluation", *spec.names, "cost", "status", *(f"residual_{k}" for k in keys), "trial"])
        for i, r in enumerate(history):
            w.writerow([i, *(f"{v:.9g}" for v in r["x"]), f"{r['cost']:.9g}", r["status"], *(f"{r['residuals'].get(k, float('nan')):.6g}"
                        for k in keys), r["folder"]])  # fmt: skip
    os.replace(tmp, path)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise InputError(f"cannot write {v!r} to TOML")


def write_fitted_toml(path: Path, spec: FitSpec, fitted: dict) -> None:
    """A config TOML (the base plus the fitted values) that `mulchwarp PROTOCOL --config` runs."""
    lines = [f"# fitted by mulchwarp fit {spec.source}; run: mulchwarp {spec.protocol} --config {path.name}"]
    for k, v in spec.base.items():
        if k not in fitted:
            lines.append(f"{k} = {_toml_value(v)}")
    lines.append("# fitted parameters")
    lines += [f"{k} = {_toml_value(float(v))}" for k, v in fitted.items()]
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def plot_fit(path: Path, spec: FitSpec, best_folder: Path, summary: dict) -> None:
    """fit.png: the fitted run's curve over the measured one, and each target against its fitted value."""
    from .outputs import _pyplot, _save
    from .runfolder import read_curve

    plt = _pyplot()
    ncol = 1 + bool(spec.targets)
    fig, axes = plt.subplots(1, ncol, figsize=(6.5 * ncol, 4.2), squeeze=False, layout="constrained")
    ax = axes[0, 0]
    if (best_folder / "curve.csv").exists():
        columns, rows = read_curve(best_folder)
        ax.plot(rows[:, columns.index("displacement_m")] * 1e3, rows[:, columns.index("force_N")], label="fitted (mulchwarp)")
    if spec.reference is not None:
        from .reference import read_reference

        ref = read_reference(spec.reference)
        ax.plot(ref.displacement_m * 1e3, ref.force_N, "k--", label="measured")
    ax.set_xlabel("displacement [mm]")
    ax.set_ylabel("force [N]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("curve", fontsize=10)
    if spec.targets:
        ax = axes[0, 1]
        names = list(spec.targets)
        target = np.array([spec.targets[k] for k in names])
        got = np.array([summary.get(k) if isinstance(summary.get(k), (int, float)) else np.nan for k in names], dtype=float)
        pos = np.arange(len(names))
        ax.bar(pos - 0.2, np.ones(len(names)), 0.4, label="target")
        ax.bar(pos + 0.2, got / target, 0.4, label="fitted")
        ax.set_xticks(pos, names, rotation=20, fontsize=8)
        ax.set_ylabel("value / target")
        ax.legend(fontsize=8)
        ax.set_title("targets", fontsize=10)
    _save(fig, path)
    plt.close(fig)
