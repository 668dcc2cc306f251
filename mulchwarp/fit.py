"""Calibration: ``mulchwarp fit SPEC.toml`` fits config parameters to a measured curve and/or scalar targets.

A fit spec::

    protocol = "tensile"
    reference = "real.csv"        # optional measured curve (displacement_mm|m, force_N), as --reference
    reference_weight = 1.0
    usd = false                   # the trials' USD files (default false)
    pictures = false              # every trial's pictures (default false: the best trial's are drawn at the end)
    seeds = [0, 1, 2, 3]          # optional: every candidate runs once per seed (the config key `seed`), and is
                                  # judged by the mean of its runs (a soil's pour scatters: see below)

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

    [optimizer]                   # scipy.optimize.differential_evolution (method = "differential_evolution")
    maxiter = 20
    popsize = 6
    seed = 0
    tol = 0.001

    [optimizer]                   # or, for one parameter and one target:
    method = "line"               # run where a line through the runs near the best crosses the target
    maxiter = 8                   # generations after the first (three candidates: the start, +- a quarter of the bounds)
    candidates = 1                # per generation: at the crossing (more: spread over the crossing +- its standard error)
    xtol = 0.006                  # stop when the crossing moves by less and is known to better (default 2 % of the bounds)

The cost is the weighted sum of squared relative residuals: (value - target) / target for
each target, and for a reference the protocol's residuals of the comparison its run's summary holds
(:attr:`mulchwarp.protocols.Protocol.reference_residuals`): for a force curve the RMS force difference over the
common range / the measured peak plus the elongation-at-break difference / the measured one (a tine's draft has no
break), for a heap profile the angle difference / the measured angle plus the rms height difference / the measured
heap's height. Every
generation's candidates run in parallel on the Dask cluster of :mod:`mulchwarp.sweep`
(a LocalCluster by default); each candidate is a trial folder ``trials/trial-<hash>``, so a
rerun reuses what finished. Writes ``fitted.toml`` (runs with ``mulchwarp PROTOCOL
--config``), ``history.csv`` (every evaluation), ``fit.json`` (parameters, residuals) and
``fit.png`` (fitted vs measured curve and targets). The trials draw no pictures (drawing them took 87 % of a
small tensile trial's wall time); the best trial's are drawn when the fit ends.

With ``seeds``, a candidate is the same config run once per seed: each target's residual is that of the mean over
the seeds' runs, and a reference curve's residuals are the mean of each run's. Every candidate runs the same seeds
(common random numbers), so two candidates differ by their parameters, not by their draws. A repose pour scatters by
about 2 deg from seed to seed (docs/soil.md): one pour per candidate would fit that noise. fit.json and history.csv
give each target's mean, its standard deviation over the seeds and its standard error.

The line method (:func:`line_search`) is for the calibration of one parameter against one measured value, where the
response is smooth and each run noisy: its answer is where the line crosses the target, with that crossing's standard
error, and it spends its runs near the answer instead of over the whole bounds. Differential evolution is for several
parameters, a reference curve, or a response with more than one crossing.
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

from .errors import InputError, require_bool, require_int_range
from .jsonio import write_json_atomic
from .sweep import (checked_reference, checked_seeds, compared_with, config_key, fit_target, linear_fit, load_toml, make_client,
                    numeric_keys, run_trial, trial_finished)

#: The fit folder's copy of its spec, written when the fit starts: it marks a fit folder for `mulchwarp inspect`
#: and `mulchwarp replot`, which rebuild the fit's candidates from it, history.csv and the trial folders.
SPEC_NAME = "fit_spec.json"

FIT_KEYS = {"protocol", "reference", "reference_weight", "base", "parameters", "start", "targets", "weights", "optimizer", "usd",
            "pictures", "seeds"}  # fmt: skip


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
    seeds: tuple = ()  # every candidate once per seed, judged by the mean; () runs each candidate once, at its config's seed


def load_fit_spec(path, reference=None) -> FitSpec:
    """Read and validate a fit spec (bounds, start, targets; the base config is checked at the start and the bounds)."""
    from .config import config_from_dict
    from .protocols import get

    data = load_toml(path, "fit spec")
    unknown = set(data) - FIT_KEYS
    if unknown:
        from .config import unknown_keys_text

        raise InputError(f"{path}: unknown keys {unknown_keys_text(unknown, FIT_KEYS)}; allowed: {sorted(FIT_KEYS)}")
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
    for table in ("targets", "weights"):
        given = data.get(table, {})
        if not isinstance(given, dict):
            raise InputError(f"{path}: [{table}] must be a table of summary key = number, got {given!r}")
        for k, v in given.items():
            if _number(v) is None or (table == "targets" and v == 0) or (table == "weights" and v < 0):
                moved = (f" ({k} = ... written after [{table}] belongs to that table in TOML: put it above the first [table])"
                         if k in FIT_KEYS else "")  # fmt: skip
                need = "a finite non-zero number (residuals are relative)" if table == "targets" else "a finite number >= 0"
                raise InputError(f"{path}: {table}.{k} must be {need}, got {v!r}{moved}")
    targets = {k: float(v) for k, v in data.get("targets", {}).items()}
    weights = {k: float(data.get("weights", {}).get(k, 1.0)) for k in targets}
    bad = set(data.get("weights", {})) - set(targets)
    if bad:
        raise InputError(f"{path}: weights for keys that are not targets: {sorted(bad)}")
    reference_weight = data.get("reference_weight", 1.0)
    if _number(reference_weight) is None or reference_weight < 0:
        raise InputError(f"{path}: reference_weight must be a finite number >= 0, got {reference_weight!r}")
    ref = reference or data.get("reference")
    if ref is not None:  # a spec's file beside the spec; --reference's as given
        ref = checked_reference(get(protocol), ref, Path(path).parent if reference is None else None)
    if not targets and ref is None:
        raise InputError(f"{path}: nothing to fit to: give [targets] and/or reference = 'measured.csv'")
    seeds = checked_seeds(path, data.get("seeds", []), "integers >= 0 (each candidate runs once per seed)")
    if seeds and ("seed" in params or "seed" in data.get("base", {})):
        raise InputError(f"{path}: seeds sets every candidate's seed; leave seed out of "
                         f"[{'parameters' if 'seed' in params else 'base'}]")  # fmt: skip
    opt = _optimizer(path, data.get("optimizer", {}), names, bounds, targets, ref)
    spec = FitSpec(protocol, dict(data.get("base", {})), tuple(names), tuple(bounds), tuple(start), targets, weights, ref,
                   float(reference_weight), opt, str(path), require_bool("usd", data.get("usd", False), path),
                   require_bool("pictures", data.get("pictures", False), path), tuple(seeds))  # fmt: skip
    cls = get(protocol).config_cls
    for corner in (spec.start, tuple(b[0] for b in bounds), tuple(b[1] for b in bounds)):
        for seed in spec.seeds[:1] or (None,):
            config_from_dict(cls, trial_config(spec, corner, seed), source=f"{path} (parameters {dict(zip(names, corner))})")
    return spec


#: The line method's line: through the candidates within this fraction of the bounds' width of the best
LINE_WINDOW = 0.25

#: [optimizer] method when none is given (and of fit folders written before there were two)
DEFAULT_METHOD = "differential_evolution"

#: [optimizer] keys and defaults of each method ("method" picks one; DEFAULT_METHOD by default)
OPTIMIZERS = {
    "differential_evolution": {"maxiter": 20, "popsize": 6, "seed": 0, "tol": 1e-3, "mutation": None, "recombination": None},
    "line": {"maxiter": 8, "candidates": 1, "xtol": None},  # xtol: 2 % of the bounds' width unless given
}


def _optimizer(path, given: dict, names: list, bounds: list, targets: dict, ref) -> dict:
    """The [optimizer] table with its method's defaults, checked: its keys, and what the line method needs."""
    if not isinstance(given, dict):
        raise InputError(f"{path}: [optimizer] must be a table, got {given!r}")
    method = given.get("method", DEFAULT_METHOD)
    if method not in OPTIMIZERS:
        raise InputError(f"{path}: optimizer.method must be one of {sorted(OPTIMIZERS)}, got {method!r}")
    defaults = OPTIMIZERS[method]
    bad = set(given) - set(defaults) - {"method"}
    if bad:
        raise InputError(f"{path}: unknown optimizer keys {sorted(bad)} for method {method!r}; allowed: {sorted(defaults)}")
    opt = {"method": method, **{k: v for k, v in defaults.items() if v is not None}, **given}
    if method == "differential_evolution":
        for k, low, high in (("maxiter", 0, 1000), ("popsize", 1, 1000), ("seed", 0, 2**32 - 1)):
            require_int_range(f"{path}: optimizer.{k}", opt[k], low, high)
        if _number(opt["tol"]) is None or opt["tol"] <= 0:
            raise InputError(f"{path}: optimizer.tol must be a finite number > 0, got {opt['tol']!r}")
        m = opt.get("mutation")
        if m is not None and not ((_number(m) is not None and 0 <= m < 2) or (isinstance(m, list) and len(m) == 2
                                  and all(_number(v) is not None and 0 <= v < 2 for v in m) and m[0] <= m[1])):  # fmt: skip
            raise InputError(f"{path}: optimizer.mutation must be a number in [0, 2) or [low, high] within it, got {m!r}")
        r = opt.get("recombination")
        if r is not None and not (_number(r) is not None and 0 <= r <= 1):
            raise InputError(f"{path}: optimizer.recombination must be a number in [0, 1], got {r!r}")
    if method == "line":
        if len(names) != 1 or len(targets) != 1 or ref is not None:
            raise InputError(f"{path}: optimizer.method 'line' fits one parameter to one target (it runs where a line through "
                             f"the runs crosses the target); this spec has {len(names)} parameters, {len(targets)} targets"
                             + (" and a reference" if ref is not None else "") + ": use method 'differential_evolution'")  # fmt: skip
        width = bounds[0][1] - bounds[0][0]
        opt.setdefault("xtol", 0.02 * width)
        for k in ("maxiter", "candidates"):
            require_int_range(f"{path}: optimizer.{k}", opt[k], 1, 1000)
        xtol = opt["xtol"]
        if not (isinstance(xtol, (int, float)) and not isinstance(xtol, bool) and 0.0 < xtol < width):
            raise InputError(f"{path}: optimizer.xtol (in {names[0]}'s unit) must be in (0, {width:g}), the bounds' width; got {xtol!r}")
        opt["xtol"] = float(xtol)
    return opt


def trial_config(spec: FitSpec, x, seed: int | None = None) -> dict:
    """The config of candidate ``x`` (at ``seed``, for a fit over seeds)."""
    return {**spec.base, **{k: float(v) for k, v in zip(spec.names, x)}, **({"seed": int(seed)} if seed is not None else {})}


def _number(v) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def run_candidate_trial(spec: FitSpec, x, seed: int | None, trials_dir: str) -> dict:
    """Run (or reuse) one trial of candidate ``x`` (at ``seed``): its status, target values and reference residuals.
    Runs on a Dask worker."""
    from .config import config_from_dict
    from .protocols import get

    config = trial_config(spec, x, seed)
    cfg = config_from_dict(get(spec.protocol).config_cls, config, source="fit candidate")
    folder = Path(trials_dir) / f"trial-{config_key(spec.protocol, cfg)}"
    summary = trial_finished(folder)
    if summary is not None and spec.reference is not None and not compared_with(summary, spec.reference):
        summary = None  # finished without this reference (another fit's trial): run again, compared with it
    status, reused = (summary["status"] if summary else None), summary is not None
    if summary is None:
        r = run_trial(spec.protocol, config, str(folder), write_usd=spec.write_usd, pictures=spec.write_pictures, reference=spec.reference)
        summary, status = r["summary"] or {}, r["status"]
    record = {**_trial_record(spec, summary, status, seed, folder.name), "reused": reused}
    missing = sorted(k for k in spec.targets if k not in summary) if summary and status != "failed" else []
    if missing:  # a target no summary has (a typo): the fit stops at its first run (:func:`check_targets_exist`)
        record.update(missing=missing, summary_numbers=numeric_keys(summary))
    return record


def _trial_record(spec: FitSpec, summary: dict, status, seed, folder: str) -> dict:
    """One trial's part of its candidate: its status, target values and reference residuals (weights applied), from
    its summary (the protocol's comparison with the reference, :attr:`mulchwarp.protocols.Protocol.reference_residuals`)."""
    from .protocols import get

    values = {k: _number(summary.get(k)) for k in spec.targets}
    ref = {}
    if spec.reference is not None and status != "failed":
        comparison = summary.get("reference") if compared_with(summary, spec.reference) else None
        ref = {k: spec.reference_weight * v for k, v in get(spec.protocol).residuals_from_reference(comparison).items()}
    return {"seed": seed, "status": status, "values": values, "reference": ref, "folder": folder}


def check_targets_exist(spec: FitSpec, record: dict) -> None:
    """InputError when a run's summary.json has no key of one of the targets (a typo: every candidate would miss it,
    and the fit would run for nothing), naming the summary's numeric keys; takes the record's own check out of it."""
    from .config import did_you_mean

    missing = record.pop("missing", None)
    numbers = record.pop("summary_numbers", [])
    if missing:
        named = ", ".join(f"{k!r}{did_you_mean(k, numbers)}" for k in missing)
        raise InputError(f"fit: [targets] {named}: not in a {spec.protocol} run's summary.json (its first run, "
                         f"{record['folder']}); its numeric keys: {', '.join(numbers)}")


def combine_trials(spec: FitSpec, x, trials: list) -> dict:
    """One candidate's evaluation from its trials (one per seed): each target's residual is that of the mean of its
    runs' values, each reference residual the mean of its runs'; weights applied. A candidate any of whose trials
    failed costs 10 per target, as a failed run does."""
    values = {k: [v for v in (t["values"][k] for t in trials) if v is not None] for k in spec.targets}
    stats = {}
    for k, vals in values.items():
        n = len(vals)
        sd = float(np.std(vals, ddof=1)) if n > 1 else None
        stats[k] = {"mean": float(np.mean(vals)) if n else None, "sd": sd, "sem": sd / math.sqrt(n) if sd is not None else None,
                    "runs": n}  # fmt: skip
    failed = [t for t in trials if t["status"] == "failed"]
    if failed:
        res = {k: 10.0 for k in spec.targets}
    else:
        res = {}
        for k, target in spec.targets.items():
            m = stats[k]["mean"] if stats[k]["runs"] == len(trials) else None  # a run without the value counts as a miss
            res[k] = spec.weights[k] * ((m - target) / abs(target) if m is not None else 1.0)
        for k in sorted({k for t in trials for k in t["reference"]}):
            res[k] = float(np.mean([t["reference"][k] for t in trials]))
    cost = float(sum(v * v for v in res.values())) if res else 1e9
    statuses = sorted({t["status"] for t in trials}, key=str)
    return {"x": [float(v) for v in x], "cost": cost, "status": "failed" if failed else "/".join(map(str, statuses)),
            "residuals": res, "targets": stats, "seeds": [t["seed"] for t in trials], "trials": trials,
            "folder": trials[0]["folder"]}  # fmt: skip


def parameter_lines(spec: FitSpec, history: list) -> dict:
    """For a fit of one parameter: per target, a line through the runs (every seed's run a point) of the candidates
    near the best, and where it crosses the target, with its standard error by the delta method
    (:func:`mulchwarp.sweep.fit_target`): the fitted value's uncertainty from the fit's own runs, which the optimiser's
    best candidate does not say. Near the best: differential evolution's nearer half of the candidates, the line
    method's those within a quarter of the bounds' width (its first generation's spacing). Either way at least three
    distinct values spread over a quarter of the bounds, so that the slope stays known where the runs gather at the
    crossing (through the gathered runs alone a line's slope is lost, and a few answers fly off:
    tools/fit_method_check.py). {} for more parameters, or too few candidates."""
    if len(spec.names) != 1 or not history:
        return {}
    best = min(history, key=lambda r: r["cost"])
    near = sorted(history, key=lambda r: abs(r["x"][0] - best["x"][0]))
    spread = LINE_WINDOW * (spec.bounds[0][1] - spec.bounds[0][0])
    window = method_of(spec) == "line"
    xs_seen = []

    def enough():  # three distinct values spread over a quarter of the bounds
        return len(xs_seen) >= 3 and max(xs_seen) - min(xs_seen) >= spread * (1.0 - 1e-9)

    for r in near:  # the window or the nearer half, and more until enough()
        if window and enough() and abs(r["x"][0] - best["x"][0]) > spread * (1.0 + 1e-9):
            break
        if r["x"][0] not in xs_seen:
            xs_seen.append(r["x"][0])
        if not window and enough() and len(xs_seen) >= (len({c["x"][0] for c in history}) + 1) // 2:
            break
    chosen = [r for r in history if r["x"][0] in xs_seen]
    out = {}
    for k, target in spec.targets.items():
        pts = [(r["x"][0], t["values"][k]) for r in chosen for t in r["trials"] if t["values"][k] is not None and r["status"] != "failed"]
        try:
            line = linear_fit(*zip(*pts)) if pts else None
        except ValueError:
            line = None
        if line is None or line["b"] == 0.0:
            continue
        at, se = fit_target(line, target)
        out[k] = {**line, "parameter": spec.names[0], "target": target, "crossing": at, "crossing_se": se,
                  "candidates": len(chosen), "range": [min(xs_seen), max(xs_seen)]}  # fmt: skip
    return out


def line_text(k: str, line: dict) -> str:
    """One line of the fit's report for :func:`parameter_lines`' line of target ``k``."""
    sign = "-" if line["b"] < 0 else "+"
    lo, hi = line["range"]
    return (f"  a line through the {line['n']} runs of the {line['candidates']} candidates nearest the best ({line['parameter']} "
            f"{lo:.4g} to {hi:.4g}): {k} = {line['a']:.4g} {sign} {abs(line['b']):.4g} {line['parameter']} (residual sd "
            f"{line['resid_sd']:.3g}); {k} = {line['target']:g} at {line['parameter']} = {line['crossing']:.4g} +- "
            f"{line['crossing_se']:.2g}")  # fmt: skip


def run_fit(spec: FitSpec, out_dir, scheduler: str | None = None, workers: int | None = None, client=None) -> dict:
    """Differential evolution over the bounds from the start point, candidates evaluated in parallel on Dask."""
    from scipy.optimize import differential_evolution

    out = Path(out_dir)
    trials = out / "trials"
    trials.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / SPEC_NAME, dataclasses.asdict(spec))  # what `inspect` and `replot` of the fit folder read
    history: list = []
    own = None
    if client is None:
        client, own = make_client(scheduler, workers)
    t0 = time.perf_counter()

    seeds = spec.seeds or (None,)
    opt = spec.optimizer
    line_method = method_of(spec) == "line"
    if line_method:
        first, per_generation = len(first_line_candidates(spec)), int(opt["candidates"])
    else:
        first = per_generation = max(5, int(opt["popsize"]) * len(spec.names))  # scipy's population (at least 5)
    most = first + per_generation * int(opt["maxiter"])
    print(f"fit: at most {most} candidates ({first} in the first generation, {per_generation} in each of at most "
          f"{int(opt['maxiter'])} more" + (f", until the line's crossing is known to {opt['xtol']:.4g} in {spec.names[0]}" if line_method else "")
          + ")" + (f" x {len(seeds)} seeds = {most * len(seeds)} runs" if spec.seeds else "")
          + f"; finished runs in {trials} are reused", file=sys.stderr, flush=True)  # fmt: skip
    generation, stopped = [0], []

    def parallel_map(_func, xs):
        from dask.distributed import as_completed

        xs = [np.asarray(x, dtype=float) for x in xs]
        jobs = [(x, seed) for x in xs for seed in seeds]  # every candidate's seeds, all at once on the cluster
        futures = client.map(run_candidate_trial, [spec] * len(jobs), [x for x, _ in jobs], [seed for _, seed in jobs],
                             [str(trials.resolve())] * len(jobs), pure=False)  # fmt: skip
        index = {f.key: i for i, f in enumerate(futures)}
        runs, t_gen, ran = [None] * len(jobs), time.perf_counter(), 0
        for done, fut in enumerate(as_completed(futures), start=1):  # a line per run: a generation can take an hour
            i = index[fut.key]
            runs[i] = r = fut.result()
            try:
                check_targets_exist(spec, r)
            except InputError as exc:
                client.cancel(futures)
                stopped.append(exc)  # scipy's differential evolution re-raises what its map raises as a RuntimeError
                raise
            x, seed = jobs[i]
            elapsed = time.perf_counter() - t_gen
            ran += not r["reused"]  # the ETA from the runs that ran (a reused one takes no time)
            eta = f"ETA {elapsed / ran * (len(jobs) - done):.0f} s" if ran else "ETA after the first run"
            got = ", ".join(f"{k} {'none' if v is None else format(v, '.4g')}" for k, v in {**r["values"], **r["reference"]}.items())
            print(f"[fit generation {generation[0]}: {done}/{len(jobs)}] {r['folder']} "
                  + _params_text(spec, x) + (f" seed {seed}" if seed is not None else "")
                  + f": {r['status']}" + (f", {got}" if got else "") + (" (reused)" if r["reused"] else "")
                  + f"; {elapsed:.0f} s, {eta}", file=sys.stderr, flush=True)  # fmt: skip
        generation[0] += 1
        records = [combine_trials(spec, x, runs[i * len(seeds):(i + 1) * len(seeds)]) for i, x in enumerate(xs)]
        history.extend(records)
        best = min(history, key=lambda r: r["cost"])
        means = ", ".join(f"{k} {'none' if v['mean'] is None else format(v['mean'], '.4g')}" for k, v in best["targets"].items())
        print(f"fit: {len(history)} evaluations, best cost {best['cost']:.4g} at "
              + _params_text(spec, best["x"]) + (f" ({means})" if means else "")
              + f", {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)  # fmt: skip
        _write_history(out / "history.csv", spec, history)
        return [r["cost"] for r in records]

    def cost(x):  # only for scipy's bookkeeping; every evaluation goes through parallel_map
        return parallel_map(None, [x])[0]

    try:
        if line_method:
            nit, message, crossing = line_search(spec, lambda xs: parallel_map(None, xs), history,
                                                 log=lambda line: print(line, file=sys.stderr, flush=True))  # fmt: skip
        else:
            res = differential_evolution(cost, bounds=list(spec.bounds), x0=np.asarray(spec.start), maxiter=int(opt["maxiter"]),
                                         popsize=int(opt["popsize"]), seed=int(opt["seed"]), tol=float(opt["tol"]),
                                         mutation=opt.get("mutation", (0.5, 1.0)), recombination=float(opt.get("recombination", 0.7)),
                                         polish=False, updating="deferred", workers=parallel_map, init="latinhypercube")  # fmt: skip
            nit, message, crossing = int(res.nit), str(res.message), None
    except RuntimeError:
        if stopped:
            raise stopped[0] from None
        raise
    finally:
        if own is not None:
            client.close()
            own.close()
    best = min(history, key=lambda r: r["cost"])
    fitted = dict(zip(spec.names, [crossing] if crossing is not None else best["x"]))  # the line method's answer is its crossing
    write_fitted_toml(out / "fitted.toml", spec, fitted)
    best_folders = [trials / t["folder"] for t in best["trials"]]
    for folder in best_folders:  # drawn without pictures: the best candidate's trials get theirs
        if (trial_finished(folder) or {}).get("pictures"):
            from .protocols import replot

            try:
                replot(folder)
            except Exception as exc:  # noqa: BLE001 - the fit's result stands without the pictures
                print(f"fit: could not draw the best trial's pictures ({type(exc).__name__}: {exc}); `mulchwarp replot "
                      f"{folder}` draws them", file=sys.stderr, flush=True)  # fmt: skip
    targets = {}
    for k, v in spec.targets.items():
        st = best["targets"][k]
        targets[k] = {"target": v, "fitted": st["mean"]}
        if spec.seeds:
            targets[k].update(sd=st["sd"], sem=st["sem"], runs=st["runs"], per_seed={str(t["seed"]): t["values"][k] for t in best["trials"]})
    report = {
        "protocol": spec.protocol,
        "parameters": fitted,
        "start": dict(zip(spec.names, spec.start)),
        "bounds": dict(zip(spec.names, spec.bounds)),
        "cost": best["cost"],
        "residuals": best["residuals"],
        "targets": targets,
        "seeds": list(spec.seeds),
        "evaluations": len(history),
        "trials_run": len(history) * max(1, len(spec.seeds)),
        "trials_reused": sum(t["reused"] for r in history for t in r["trials"]),  # finished before this call (a rerun's)
        "generations": nit,
        "optimizer": {**opt, "method": "line" if line_method else "scipy.optimize.differential_evolution", "message": message},
        "wall_s": time.perf_counter() - t0,
        "best_trial": best["folder"],
        "best_trials": [f.name for f in best_folders],
    }
    notes = []
    if len(spec.seeds) > 1 and spec.targets and all(r["targets"][k]["sd"] in (0.0, None) for r in history for k in spec.targets):
        notes.append(f"every candidate's {len(spec.seeds)} seeds gave the same target values: the seed changes nothing in this "
                     f"{spec.protocol} config (leave seeds out, and the fit runs {len(spec.seeds)} x faster)")  # fmt: skip
    report["notes"] = notes
    report["lines"] = parameter_lines(spec, history)
    write_json_atomic(out / "fit.json", report)
    plot_fit(out / "fit.png", spec, best_folders, best, history, report["lines"])
    over = f" over seeds {list(spec.seeds)}" if spec.seeds else ""
    lines = [f"fit of {spec.protocol}{over}: {len(history)} evaluations ({_runs_text(report)}) in {report['wall_s']:.0f} s, "
             + (f"by a line through the runs: {message}" if line_method else f"cost {best['cost']:.4g}")]  # fmt: skip
    if line_method:  # the value where the line crosses the target, and the candidate nearest the target
        line = report["lines"].get(next(iter(spec.targets)))
        err = f" +- {line['crossing_se']:.2g}" if line is not None else ""
        lines.append(f"  {spec.names[0]} = {fitted[spec.names[0]]:.6g}{err} (where the line crosses the target; start {spec.start[0]:.6g})")
        lines.append(f"  the candidate nearest the target, {_params_text(spec, best['x'])}, cost {best['cost']:.4g}:")
    else:
        lines += [f"  {k} = {v:.6g} (start {s:.6g})" for (k, v), s in zip(fitted.items(), spec.start)]
    lines += [_target_text(k, target, best["targets"][k]) for k, target in spec.targets.items()]
    lines += [line_text(k, line) for k, line in report["lines"].items()]
    lines += _reference_lines(spec, best)
    lines += [f"note: {n}" for n in notes]
    report["text"] = "\n".join(lines)
    return report


def method_of(spec: FitSpec) -> str:
    """The spec's optimizer method (:data:`DEFAULT_METHOD` for fit folders written before there were two)."""
    return spec.optimizer.get("method", DEFAULT_METHOD)


def first_line_candidates(spec: FitSpec) -> list:
    """The line method's first generation: the start and a quarter of the bounds' width either side (LINE_WINDOW), the
    three moved together into the bounds where the start lies near one."""
    (lo, hi), = spec.bounds
    w = hi - lo
    xs = spec.start[0] + w * LINE_WINDOW * np.array([-1.0, 0.0, 1.0])
    xs += max(lo - xs[0], 0.0) - max(xs[-1] - hi, 0.0)
    return [[float(min(max(x, lo), hi))] for x in xs]


def line_search(spec: FitSpec, evaluate, history: list, log=lambda line: None) -> tuple:
    """The line method: one parameter to one target, for a response that is smooth and noisy (a heap's angle against
    the rolling resistance, its pours 2 deg apart). Each generation fits a line through the runs of the candidates
    near the best (:func:`parameter_lines`: every seed's run a point) and runs the next candidates where it crosses the
    target: one there, or ``candidates`` spread over the crossing +- its standard error. Runs near the answer narrow
    the crossing's error most, which differential evolution's spread-out candidates do not (docs/soil.md). Stops when
    the crossing moved by less than ``xtol`` and its standard error is below ``xtol``, when the line crosses outside the
    bounds with the bound's runs in it, or after ``maxiter`` generations after the first. The line keeps candidates
    spread over a quarter of the bounds, so that its slope stays known as the runs gather at the crossing.
    tools/fit_method_check.py runs it on a model of the repose calibration: the answer's error, and how often the
    truth lies within its standard error.

    ``evaluate(xs)`` runs the candidates ``xs`` and appends their records to ``history``; ``log`` gets a line per
    generation (where the line crosses, and what runs next). Returns (generations after the first, the reason it
    stopped, the fitted value: the last crossing, within the bounds)."""
    (lo, hi), = spec.bounds
    opt = spec.optimizer
    k, target = next(iter(spec.targets.items()))
    xtol, n = float(opt["xtol"]), int(opt["candidates"])
    evaluate(first_line_candidates(spec))
    previous, generations = None, 0
    while True:
        line = parameter_lines(spec, history).get(k)
        if line is None:
            best = min(history, key=lambda r: r["cost"])
            return generations, f"{k} does not change with {spec.names[0]} near the best: no line crosses the target", best["x"][0]
        at, se = line["crossing"], line["crossing_se"]
        x = min(max(at, lo), hi)
        seen = {r["x"][0] for r in history}
        if at != x and x in seen:  # the bound's runs are in the line already: running it again says nothing new
            return generations, (f"the line crosses {k} = {target:g} at {spec.names[0]} = {at:.4g}, outside the bounds [{lo:g}, {hi:g}], "
                                 f"with the bound's runs in it: the target is not reached within the bounds (widen them, or "
                                 f"check that {k} changes with {spec.names[0]})"), x  # fmt: skip
        if previous is not None and abs(x - previous) < xtol and se < xtol:
            return generations, f"converged: the crossing moved by {abs(x - previous):.2g} and is known to +- {se:.2g} (xtol {xtol:g})", x
        if generations >= int(opt["maxiter"]):
            return generations, (f"maxiter: {generations} generations after the first; the crossing is known to +- {se:.2g} "
                                 f"(xtol {xtol:g}): more generations narrow it"), x  # fmt: skip
        spread = min(se if math.isfinite(se) else math.inf, LINE_WINDOW * (hi - lo))
        offsets = np.linspace(-1.0, 1.0, n) if n > 1 else np.zeros(1)
        xs = [v for v in dict.fromkeys(float(min(max(x + spread * f, lo), hi)) for f in offsets) if v not in seen]
        if not xs:  # (a candidate run twice would count its runs twice in the line)
            return generations, f"the next candidates ({spec.names[0]} = {x:.6g} +- {spread:.2g}) were run already", x
        moved = f", moved by {abs(x - previous):.2g}" if previous is not None else ""
        log(f"fit: the line through the runs of {line['candidates']} candidates crosses {k} = {target:g} at {spec.names[0]} = "
            f"{at:.4g} +- {se:.2g}{moved} (xtol {xtol:g}); generation {generations + 1} runs {spec.names[0]} = "
            + ", ".join(f"{v:.4g}" for v in xs))  # fmt: skip
        evaluate([[v] for v in xs])
        previous, generations = x, generations + 1


def _target_text(k: str, target: float, stats: dict) -> str:
    """One line of the report and inspect: a target, the best candidate's value (with seeds its mean and spread)."""
    got = "none" if stats["mean"] is None else format(stats["mean"], ".6g")
    spread = f" (mean of {stats['runs']} runs, sd {stats['sd']:.3g}, standard error {stats['sem']:.3g})" if stats["sd"] is not None else ""
    return f"  {k}: target {target:.6g}, fitted {got}{spread}"


def _params_text(spec: FitSpec, x) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in zip(spec.names, x))


def _reference_lines(spec: FitSpec, best: dict) -> list:
    """The best candidate's residuals against the reference (the mean over its runs), for the report and inspect."""
    if spec.reference is None:
        return []
    res = {k: v for k, v in best["residuals"].items() if k not in spec.targets}
    over = f" (mean over its {len(best['trials'])} runs)" if len(best["trials"]) > 1 else ""
    return [f"  against {Path(spec.reference).name}{over}: " + ", ".join(f"{k} {v:.4g}" for k, v in res.items())
            + "; each trial's summary.json has its comparison, its pictures the overlay"]  # fmt: skip


def _runs_text(report: dict) -> str:
    reused = report.get("trials_reused") or 0
    return f"{report['trials_run']} runs" + (f", {reused} of them finished before this call and reused" if reused else "")


def _write_history(path: Path, spec: FitSpec, history: list) -> None:
    """history.csv: a row per candidate (its parameters, cost, residuals; with seeds each target's mean and sd over them)."""
    keys = sorted({k for r in history for k in r["residuals"]})
    spread = [(k, stat) for k in spec.targets for stat in ("mean", "sd")] if spec.seeds else []
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["evaluation", *spec.names, "cost", "status", *(f"residual_{k}" for k in keys), *(f"{stat}_{k}" for k, stat in spread),
                    "trial" if not spec.seeds else "trials"])  # fmt: skip
        for i, r in enumerate(history):
            w.writerow([i, *(f"{v:.9g}" for v in r["x"]), f"{r['cost']:.9g}", r["status"], *(f"{r['residuals'].get(k, float('nan')):.6g}"
                        for k in keys), *("" if r["targets"][k][stat] is None else f"{r['targets'][k][stat]:.6g}" for k, stat in spread),
                        " ".join(t["folder"] for t in r["trials"])])  # fmt: skip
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
    if spec.seeds:
        lines.append(f"# fitted over seeds {list(spec.seeds)}: the targets are the mean of a run per seed, and one run (any --seed) "
                     f"scatters about that mean (fit.json: each target's sd)")  # fmt: skip
    for k, v in spec.base.items():
        if k not in fitted:
            lines.append(f"{k} = {_toml_value(v)}")
    lines.append("# fitted parameters")
    lines += [f"{k} = {_toml_value(float(v))}" for k, v in fitted.items()]
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def plot_fit(path: Path, spec: FitSpec, best_folders: list, best: dict, history: list, lines: dict) -> None:
    """fit.png: the fitted run's force curve over the measured one (protocols whose --reference is a force curve), each
    target against its fitted value (with seeds: the mean, the sd as a bar and each seed's run as a dot), and the
    fit's path: with one parameter each candidate's first target against it, else the cost of every evaluation."""
    from .outputs import _pyplot, _save
    from .protocols import get
    from .runfolder import read_curve

    plt = _pyplot()
    curve = get(spec.protocol).read_reference is None  # its runs' curve.csv is the force curve a reference would be
    ncol = 1 + curve + bool(spec.targets)
    fig, axes = plt.subplots(1, ncol, figsize=(5.6 * ncol, 4.2), squeeze=False, layout="constrained")
    axes = list(axes[0])
    if curve:
        ax = axes.pop(0)
        for i, folder in enumerate(best_folders):
            if (folder / "curve.csv").exists():
                columns, rows = read_curve(folder)
                label = "fitted (mulchwarp)" if len(best_folders) == 1 else f"fitted, seed {best['seeds'][i]}"
                ax.plot(rows[:, columns.index("displacement_m")] * 1e3, rows[:, columns.index("force_N")], label=label, lw=1.2)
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
        ax = axes.pop(0)
        names = list(spec.targets)
        target = np.array([spec.targets[k] for k in names])
        st = [best["targets"][k] for k in names]
        got = np.array([np.nan if s["mean"] is None else s["mean"] for s in st], dtype=float)
        sd = np.array([np.nan if s["sd"] is None else s["sd"] for s in st], dtype=float)
        pos = np.arange(len(names))
        ax.bar(pos - 0.2, np.ones(len(names)), 0.4, label="target")
        ax.bar(pos + 0.2, got / np.abs(target), 0.4, yerr=sd / np.abs(target) if spec.seeds else None, capsize=4,
               label="fitted" + (f" (mean +- sd of {len(spec.seeds)} seeds)" if spec.seeds else ""))  # fmt: skip
        if spec.seeds:
            for i, k in enumerate(names):
                vals = [t["values"][k] for t in best["trials"] if t["values"][k] is not None]
                ax.plot(np.full(len(vals), i + 0.2), np.array(vals) / abs(target[i]), "k.", ms=5)
        ax.set_xticks(pos, names, rotation=20, fontsize=8)
        ax.set_ylabel("value / target")
        ax.legend(fontsize=8)
        ax.set_title("targets", fontsize=10)
    ax = axes.pop(0)
    if len(spec.names) == 1 and spec.targets:  # the response the fit walked along, and where it crosses the target
        k, name = next(iter(spec.targets)), spec.names[0]
        xs = np.array([r["x"][0] for r in history])
        ys = np.array([np.nan if r["targets"][k]["mean"] is None else r["targets"][k]["mean"] for r in history], dtype=float)
        err = np.array([np.nan if r["targets"][k]["sd"] is None else r["targets"][k]["sd"] for r in history], dtype=float)
        ax.errorbar(xs, ys, yerr=err if spec.seeds else None, fmt="o", ms=4, capsize=3, alpha=0.7,
                    label="candidates" + (" (mean +- sd over the seeds)" if spec.seeds else ""))  # fmt: skip
        ax.axhline(spec.targets[k], color="k", ls="--", lw=1, label=f"target {spec.targets[k]:g}")
        line = lines.get(k)  # parameter_lines
        if line is not None:
            lx = np.array(line["range"])
            ax.plot(lx, line["a"] + line["b"] * lx, "g-", lw=1.2,
                    label=f"line near the best: {name} = {line['crossing']:.3g} +- {line['crossing_se']:.2g}")  # fmt: skip
        if method_of(spec) == "line" and line is not None:  # its answer is the crossing; the best candidate lies near it
            ax.plot([best["x"][0]], [best["targets"][k]["mean"]], "r*", ms=12, label=f"nearest the target: {name} = {best['x'][0]:.4g}")
            ax.axvspan(line["crossing"] - line["crossing_se"], line["crossing"] + line["crossing_se"], color="g", alpha=0.15,
                       label=f"fitted {name} (the line's crossing +- its standard error)")  # fmt: skip
        else:
            ax.plot([best["x"][0]], [best["targets"][k]["mean"]], "r*", ms=12, label=f"fitted {name} = {best['x'][0]:.4g}")
        ax.set_xlabel(name)
        ax.set_ylabel(k)
        ax.set_title("the fit's candidates", fontsize=10)
    elif len(spec.names) == 1:  # a reference alone: the cost the fit walked along
        ax.semilogy([r["x"][0] for r in history], [max(r["cost"], 1e-300) for r in history], "o", ms=4, alpha=0.7, label="candidates")
        ax.semilogy([best["x"][0]], [max(best["cost"], 1e-300)], "r*", ms=12, label=f"fitted {spec.names[0]} = {best['x'][0]:.4g}")
        ax.set_xlabel(spec.names[0])
        ax.set_ylabel("cost")
        ax.set_title("the fit's candidates", fontsize=10)
    else:
        ax.semilogy(np.arange(len(history)), [max(r["cost"], 1e-300) for r in history], "o", ms=3)
        ax.set_xlabel("evaluation")
        ax.set_ylabel("cost")
        ax.set_title("cost of every evaluation", fontsize=10)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    _save(fig, path)
    plt.close(fig)


def is_fit_folder(folder) -> bool:
    return (Path(folder) / SPEC_NAME).is_file()


def load_fit_folder(folder) -> tuple:
    """(spec, history) of a fit folder: the spec from fit_spec.json, and each candidate of history.csv rebuilt from its
    trial folders' summaries (read only: nothing runs), as the fit judged it."""
    folder = Path(folder)
    try:
        data = json.loads((folder / SPEC_NAME).read_text())
        spec = FitSpec(**{k: tuple(tuple(v) if isinstance(v, list) else v for v in data[k]) if k in ("names", "bounds", "start", "seeds")
                          else data[k] for k in data})  # fmt: skip
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{folder / SPEC_NAME}: not a readable fit spec ({exc})") from None
    history = []
    path = folder / "history.csv"
    if path.exists():
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        for row in rows:
            x = [float(row[k]) for k in spec.names]
            names = (row.get("trials") or row.get("trial") or "").split()
            history.append(combine_trials(spec, x, [_read_trial(spec, folder / "trials" / n, seed) for n, seed in
                                                    zip(names, spec.seeds or (None,) * len(names))]))  # fmt: skip
    return spec, history


def _read_trial(spec: FitSpec, folder: Path, seed) -> dict:
    summary = trial_finished(folder) or {}
    return {**_trial_record(spec, summary, summary.get("status", "unfinished"), seed, folder.name), "reused": True}


def describe_fit(folder) -> list:
    """Lines that say what a fit folder holds (``mulchwarp inspect FIT``): its protocol, parameters and targets, how far
    it went, the best candidate with each target's mean (and spread over the seeds), and its files."""
    folder = Path(folder)
    spec, history = load_fit_folder(folder)
    over = f" over seeds {list(spec.seeds)}" if spec.seeds else ""
    lines = [f"fit of {spec.protocol}{over}: " + ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in zip(spec.names, spec.bounds))]
    aims = [f"{k} = {v:g}" for k, v in spec.targets.items()] + ([f"reference {Path(spec.reference).name}"] if spec.reference else [])
    lines.append("to: " + ", ".join(aims))
    report = None
    try:
        report = json.loads((folder / "fit.json").read_text())
    except (OSError, ValueError):
        pass
    runs = len(history) * max(1, len(spec.seeds))
    if report is None:
        lines.append(f"unfinished (or still running): {len(history)} candidates evaluated ({runs} runs); `mulchwarp fit {spec.source} --out {folder}` goes on "
                     "from where it stopped (finished runs are reused)" if history else "unfinished: no candidate evaluated yet")  # fmt: skip
    else:
        lines.append(f"finished: {report['evaluations']} candidates ({_runs_text({'trials_run': runs, **report})}), {report['generations']} "
                     f"generation{'s' * (report['generations'] != 1)} in {report['wall_s']:.0f} s")  # fmt: skip
    if history:
        best = min(history, key=lambda r: r["cost"])
        if method_of(spec) == "line" and report is not None:
            lines.append(f"fitted by a line through the runs ({report['optimizer']['message']}): "
                         + ", ".join(f"{k} = {v:.6g}" for k, v in report["parameters"].items()))  # fmt: skip
        lines.append(f"best (cost {best['cost']:.4g}): " + ", ".join(f"{k} = {v:.6g}" for k, v in zip(spec.names, best["x"])))
        lines += [_target_text(k, target, best["targets"][k]) for k, target in spec.targets.items()]
        lines.append("  its trials: " + " ".join(t["folder"] for t in best["trials"]))
        lines += [line_text(k, line) for k, line in parameter_lines(spec, history).items()]
        lines += _reference_lines(spec, best)
    lines += [f"note: {n}" for n in (report or {}).get("notes", [])]
    made = [n for n in ("fitted.toml", "fit.json", "history.csv", "fit.png") if (folder / n).exists()]
    lines.append("files: " + ", ".join(made) + "; each trials/trial-<hash>/ is a run folder (inspect it)")
    return lines


def replot_fit(folder) -> Path:
    """Redraw a fit folder's fit.png from its spec, history.csv and trial folders (as the fit drew it)."""
    folder = Path(folder)
    spec, history = load_fit_folder(folder)
    if not history:
        raise InputError(f"{folder}: no candidate evaluated yet (history.csv has none): nothing to draw")
    best = min(history, key=lambda r: r["cost"])
    plot_fit(folder / "fit.png", spec, [folder / "trials" / t["folder"] for t in best["trials"]], best, history, parameter_lines(spec, history))
    return folder / "fit.png"
