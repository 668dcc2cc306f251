"""A sweep's results as a Markdown table and a line plot: responses against one parameter, one line per value of another.

    python tools/sweep_table.py runs/sweep-sweep_pickup/results.csv --x working_depth_mm --series speed_km_h \\
        --y lifted_fraction,mean_draft_N,soil_particles_moved --out docs/img/pickup_study.png

Prints the table (the varied parameters, then the responses; one row per finished trial,
sorted) and writes the plot (one panel per response). Reads only results.csv, so it works on
any protocol's sweep, finished or not (unfinished trials are left out).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

DONE = ("separated", "max_elongation")


def read_results(path: Path) -> list:
    with open(path, newline="") as fh:
        return [r for r in csv.DictReader(fh) if r.get("status") in DONE]


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return v


def table(rows: list, columns: list) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        cells = []
        for c in columns:
            v = _num(r.get(c, ""))
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: list, x: str, series: str | None, ys: list, out: Path) -> None:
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
            if pts:
                ax.plot(*zip(*pts), "o-", ms=4, label=f"{series} {label}" if series else None)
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
    p.add_argument("results", type=Path, help="a sweep's results.csv")
    p.add_argument("--x", required=True, help="the parameter on the x axis")
    p.add_argument("--series", help="one line per value of this parameter")
    p.add_argument("--y", required=True, help="comma-separated responses")
    p.add_argument("--out", type=Path, help="the plot (PNG); default: next to results.csv")
    args = p.parse_args(argv)
    if not args.results.is_file():
        print(f"sweep_table: {args.results} does not exist", file=sys.stderr)
        return 2
    rows = read_results(args.results)
    ys = [y.strip() for y in args.y.split(",") if y.strip()]
    missing = [c for c in [args.x, args.series, *ys] if c and rows and c not in rows[0]]
    if missing:
        print(f"sweep_table: {args.results} has no column {missing}; it has {list(rows[0])}", file=sys.stderr)
        return 2
    key = [c for c in (args.x, args.series) if c]
    rows.sort(key=lambda r: tuple(_num(r[c]) if isinstance(_num(r[c]), float) else 0.0 for c in key))
    print(table(rows, key + ys))
    plot(rows, args.x, args.series, ys, args.out or args.results.with_name("study.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
