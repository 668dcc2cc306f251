"""A sweep's results as a Markdown table and a line plot: responses against one parameter, one line per value of another.

    python tools/sweep_table.py runs/sweep-sweep_pickup/results.csv --x working_depth_mm --series speed_km_h \\
        --y lifted_fraction,mean_draft_N,soil_particles_moved --out docs/img/pickup_study.png

Prints the table (the varied parameters, then the responses; one row per finished trial,
sorted) and writes the plot (one panel per response). Reads only results.csv, so it works on
any protocol's sweep, finished or not (unfinished trials are left out).

A sweep over seeds, read as a calibration curve (`--over seed`: a row per point, each response's mean +- sample sd
over the seeds there and their count; the plot draws the means with sd bars and each seed as a dot), and the parameter
that gives a measured value (`--target`: where each series' mean curve, straight between the points, crosses it, and
where the curves one standard error of the mean above and below it do)::

    python tools/sweep_table.py /tmp/sweep_repose/results.csv --x soil_rolling_friction --series soil_friction \
        --y angle_deg --over seed --target angle_deg=30 --out docs/img/repose_calibration.png

``--fit linear`` also fits a line to each series' trials (every seed a point, so a noisy mean curve is read as the
trend it scatters about) and gives each target's x on it with its standard error.

Several results.csv of one protocol read as one (a coarse sweep and a finer one between its points; a trial in both
counts once): ``python tools/sweep_table.py COARSE/results.csv FINE/results.csv --x ... --over seed``.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from mulchwarp.sweep import fit_target, linear_fit  # noqa: F401 - the line through a sweep's trials, shared with the fit


def read_results(path: Path) -> list:
    """The finished trials' rows of a results.csv (the sweep's own FINISHED_STATUSES)."""
    from mulchwarp.sweep import FINISHED_STATUSES

    with open(path, newline="") as fh:
        return [r for r in csv.DictReader(fh) if r.get("status") in FINISHED_STATUSES]


def swept_parameters(columns: list) -> list:
    """The parameters a results.csv varies: its columns between "folder" and "status" (the sweep tool writes them so)."""
    return columns[columns.index("folder") + 1 : columns.index("status")] if {"folder", "status"} <= set(columns) else []


def merge_results(tables: list) -> list:
    """The finished rows of several results.csv (a coarse sweep and a finer one of the same protocol), each trial once:
    the sweep tool names a trial by a hash of its protocol and whole config, so one met twice is the same run."""
    seen, out = set(), []
    for rows in tables:
        for r in rows:
            key = r.get("trial") or id(r)
            if key not in seen:
                seen.add(key)
                out.append(r)
    return out


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return v


def means_over(rows: list, over: str, keys: list, ys: list) -> list:
    """The rows that share ``keys``' values, merged over ``over`` (the seed): one row per point with ``n`` (the trials)
    and, for each response y, ``y`` (the mean), ``y_sd`` (sample sd; 0 for one trial) and ``y_sem`` (sd / sqrt n)."""
    import math

    from mulchwarp.sweep import seed_mean

    groups: dict = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k, "") for k in keys), []).append(r)
    out = []
    for key, rs in groups.items():
        row = dict(zip(keys, key))
        row["n"] = len(rs)
        row[over] = " ".join(str(r.get(over, "")) for r in rs)
        for y in ys:
            vals = [_num(r.get(y)) for r in rs]
            mean, sd, vals = seed_mean(v for v in vals if isinstance(v, float) and math.isfinite(v))  # as statistics.json
            if vals:
                row[y], row[f"{y}_sd"], row[f"{y}_sem"] = mean, sd, sd / math.sqrt(len(vals))
                row[f"{y}_values"] = vals
        out.append(row)
    return out


def crossings(xs: list, ys: list, value: float) -> list:
    """Where the polyline through (xs, ys), sorted by x, takes ``value`` (linear between the points; a point that
    equals it counts once)."""
    pts = sorted(zip(xs, ys))
    found = []
    for (x0, y0), (x1, y1) in zip(pts, pts[1:]):
        if y0 == value and (not found or found[-1] != x0):
            found.append(x0)
        if (y0 - value) * (y1 - value) < 0:
            found.append(x0 + (value - y0) * (x1 - x0) / (y1 - y0))
    if pts and pts[-1][1] == value and (not found or found[-1] != pts[-1][0]):
        found.append(pts[-1][0])
    return found


def target_lines(rows: list, x: str, series: str | None, y: str, value: float) -> list:
    """One line per series: the x where its mean curve of y crosses ``value``, and the range from the mean +- sem
    curves (``rows`` from :func:`means_over`), or that the value lies outside what the sweep reached."""
    groups: dict = {}
    for r in rows:
        if isinstance(_num(r.get(x)), float) and isinstance(_num(r.get(y)), float):
            groups.setdefault(r.get(series, "") if series else "", []).append(r)
    lines = []
    for label, rs in sorted(groups.items(), key=lambda kv: _num(kv[0]) if isinstance(_num(kv[0]), float) else 0.0):
        rs = sorted(rs, key=lambda r: _num(r[x]))
        xs, ys = [_num(r[x]) for r in rs], [_num(r[y]) for r in rs]
        sems = [r.get(f"{y}_sem", 0.0) for r in rs]
        name = f"{series} {label}: " if series else ""
        if len(set(xs)) < len(xs):
            lines.append(f"{name}several trials at one {x} (seeds?): merge them with --over first")
            continue
        at = crossings(xs, ys, value)
        if not at:
            lines.append(f"{name}{y} {value:g} is outside the swept values ({min(ys):.4g} to {max(ys):.4g}) over {x} {xs[0]:g}-{xs[-1]:g}")
            continue
        above = crossings(xs, [v + e for v, e in zip(ys, sems)], value)
        below = crossings(xs, [v - e for v, e in zip(ys, sems)], value)
        spread = ""
        if not any(sems):  # one trial per point, or no scatter: no range to give
            pass
        elif above and below:
            spread = f" ({min(above + below):.3g} to {max(above + below):.3g} within one standard error of the means)"
        elif above or below:  # one of the curves a standard error off never reaches the value inside the sweep
            spread = f" (one standard error of the means reaches past the swept {x}, {xs[0]:g}-{xs[-1]:g}, from {(above or below)[0]:.3g})"
        lines.append(f"{name}{y} {value:g} at {x} " + ", ".join(f"{a:.3g}" for a in at) + spread)
    return lines


def fit_lines(rows: list, x: str, series: str | None, y: str, targets: list) -> tuple:
    """Per series a line fitted to the trials (:func:`linear_fit`): its equation, and for each (y, value) of ``targets``
    the x it gives with its standard error, said to be outside the trials' x where it is. Returns (lines, {series: fit})."""
    groups: dict = {}
    for r in rows:
        if isinstance(_num(r.get(x)), float) and isinstance(_num(r.get(y)), float):
            groups.setdefault(r.get(series, "") if series else "", []).append((_num(r[x]), _num(r[y])))
    lines, fits = [], {}
    for label, pts in sorted(groups.items(), key=lambda kv: _num(kv[0]) if isinstance(_num(kv[0]), float) else 0.0):
        name = f"{series} {label}: " if series else ""
        try:
            fit = linear_fit(*zip(*pts))
        except ValueError as exc:
            lines.append(f"{name}no line: {exc}")
            continue
        fits[label] = fit
        xs = [p[0] for p in pts]
        sign = "-" if fit["b"] < 0 else "+"
        lines.append(f"{name}{y} = {fit['a']:.4g} (+- {fit['se_a']:.2g}) {sign} {abs(fit['b']):.4g} (+- {fit['se_b']:.2g}) x {x}; "
                     f"residual sd {fit['resid_sd']:.3g} over {fit['n']} trials")  # fmt: skip
        for ty, value in targets:
            if ty != y:
                continue
            at, se = fit_target(fit, value)
            where = "" if min(xs) <= at <= max(xs) else f" (outside the trials' {x}, {min(xs):g}-{max(xs):g}: an extrapolation)"
            lines.append(f"{name}{y} {value:g} on the line at {x} {at:.3g} +- {se:.2g}{where}")
    return lines, fits


def table(rows: list, columns: list) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        cells = []
        for c in columns:
            v = _num(r.get(c, ""))
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: list, x: str, series: str | None, ys: list, out: Path, fits: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = {}
    for r in rows:
        groups.setdefault(r.get(series, "") if series else "", []).append(r)
    fig, axes = plt.subplots(1, len(ys), figsize=(3.4 * len(ys) + 0.6, 3.2), squeeze=False, layout="constrained")
    for ax, y in zip(axes[0], ys):
        for label, rs in sorted(groups.items(), key=lambda kv: _num(kv[0]) if isinstance(_num(kv[0]), float) else 0.0):
            pts = sorted((_num(r[x]), _num(r[y])) for r in rs if isinstance(_num(r.get(x)), float) and isinstance(_num(r.get(y)), float))
            if pts and any(f"{y}_sd" in r for r in rs):  # means over seeds: sd bars, and each seed's trial as a dot
                by_x = {_num(r[x]): r for r in rs}
                line = ax.errorbar(*zip(*pts), yerr=[by_x[px][f"{y}_sd"] for px, _ in pts], fmt="o-", ms=4, capsize=3,
                                   label=f"{series} {label}" if series else None)  # fmt: skip
                dots = [(px, v) for px, _ in pts for v in by_x[px].get(f"{y}_values", [])]
                if dots:
                    ax.plot(*zip(*dots), ".", ms=3, alpha=0.45, color=line[0].get_color())
            elif pts:
                line = ax.plot(*zip(*pts), "o-", ms=4, label=f"{series} {label}" if series else None)
            fit = (fits or {}).get(y, {}).get(label)
            if fit and pts:  # the line fitted to the trials, over their x
                xx = [min(p[0] for p in pts), max(p[0] for p in pts)]
                ax.plot(xx, [fit["a"] + fit["b"] * v for v in xx], "--", lw=1, color=line[0].get_color())
        ax.set_xlabel(x, fontsize=8)
        ax.set_ylabel(y, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    if series:
        axes[0, 0].legend(fontsize=7)
    tmp = out.with_name(out.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    tmp.replace(out)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path, nargs="+", help="a sweep's results.csv, or several of the same protocol (a coarse sweep and a "
                   "finer one: their finished trials together, each once)")  # fmt: skip
    p.add_argument("--x", required=True, help="the parameter on the x axis")
    p.add_argument("--series", help="one line per value of this parameter")
    p.add_argument("--y", required=True, help="comma-separated responses")
    p.add_argument("--out", type=Path, help="the plot (PNG); default: next to results.csv")
    p.add_argument("--over", metavar="COLUMN", help="merge the trials that differ only in this column (seed): mean +- sd")
    p.add_argument("--target", metavar="Y=VALUE", action="append", default=[],
                   help="print where each series' mean curve of Y crosses VALUE (with --over: and its standard-error range)")
    p.add_argument("--fit", choices=["linear"], help="also fit a line to each series' trials (every seed a point): its equation, "
                   "residual sd, and for each --target the x on it with its standard error; drawn dashed")  # fmt: skip
    args = p.parse_args(argv)
    for path in args.results:
        if not path.is_file():
            print(f"sweep_table: {path} does not exist", file=sys.stderr)
            return 2
    ys = [y.strip() for y in args.y.split(",") if y.strip()]
    tables = []
    for path in args.results:
        rows = read_results(path)
        missing = [c for c in [args.x, args.series, *ys] if c and rows and c not in rows[0]]
        if missing:
            print(f"sweep_table: {path} has no column {missing}; it has {list(rows[0])}", file=sys.stderr)
            return 2
        if args.over and rows and args.over not in rows[0]:
            print(f"sweep_table: {path} has no column {args.over!r} to merge over", file=sys.stderr)
            return 2
        tables.append(rows)
    rows = merge_results(tables)
    targets = []
    for t in args.target:
        name, _, value = t.partition("=")
        if name not in ys or not isinstance(_num(value), float):
            print(f"sweep_table: --target {t!r} must be Y=VALUE with Y one of --y ({', '.join(ys)})", file=sys.stderr)
            return 2
        targets.append((name, _num(value)))
    if args.over and rows:  # merge over one column only: any other swept parameter (in any of the files) must not vary
        params = list(dict.fromkeys(c for table in tables if table for c in swept_parameters(list(table[0]))))
        others = [c for c in params if c not in (args.x, args.series, args.over) and len({r.get(c, "") for r in rows}) > 1]
        if others:
            print(f"sweep_table: the trials also differ in {others}: --over {args.over} would average them together; "
                  f"give one as --series, or a results.csv of one value of it", file=sys.stderr)  # fmt: skip
            return 2
    key = [c for c in (args.x, args.series) if c]
    columns = key + ys
    fitted, fits = [], {}
    if args.fit:  # on the trials, before any merge over the seeds
        for y in ys:
            lines, fits[y] = fit_lines(rows, args.x, args.series, y, targets)
            fitted += lines
    if args.over:
        rows = means_over(rows, args.over, key, ys)
        columns = key + ["n"] + [c for y in ys for c in (y, f"{y}_sd")]
    rows.sort(key=lambda r: tuple(_num(r[c]) if isinstance(_num(r[c]), float) else 0.0 for c in key))
    print(table(rows, columns))
    for name, value in targets:
        print("\n".join(target_lines(rows, args.x, args.series, name, value)))
    if fitted:
        print("\n".join(fitted))
    plot(rows, args.x, args.series, ys, args.out or args.results[0].with_name("study.png"), fits)
    return 0


if __name__ == "__main__":
    sys.exit(main())
