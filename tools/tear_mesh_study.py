"""Mesh objectivity of the trouser tear: the paper's elastic-brittle bond vs the cohesive bond at two spacings.

    python tools/tear_mesh_study.py                 # reduced trouser 20 x 40 mm, slit 15 mm, u = 1 and 0.5 mm
    python tools/tear_mesh_study.py --out docs/img  # also writes tear_mesh_study.png
    python tools/tear_mesh_study.py --length-mm 80 --laws cohesive   # a 65 mm tear: the steady state (~5 min)
    python tools/tear_mesh_study.py --resolved      # a film the 1 mm lattice resolves, 40 x 40 mm (~2.5 min)

For each law and spacing it runs the reduced trouser tear (legs clamped over 6 mm,
compression bonds, speed-up 50) and reports the mean tear force over the standard's
window (tear front 20-80 % of the unslit length), the saw-tooth amplitude (standard
deviation of the force in that window, relative to the mean), the bonds broken per mm
of tear, the energy the broken bonds dissipated per unit tear length against G_c D,
and the cohesive prediction (mulchwarp.laws.cohesive.trouser_tear_force_N).

For the cohesive law it also closes the energy budget of the whole run
(mulchwarp.laws.cohesive.bond_energy_J): the work of the grips, against what the broken
bonds dissipated, what intact but damaged bonds dissipated, what the bonds still store,
and the rest, which the dynamics took (snaps, damping); each per unit tear length over
G_c D. With several spacings it prints how the mean tear force changes from each
spacing to the next finer one (docs/tear.md: 1 -> 0.5 -> 0.25 mm).
"""

from __future__ import annotations

import argparse
import json
import tempfile

import numpy as np

from mulchwarp.laws.cohesive import bond_energy_J, trouser_tear_force_N
from mulchwarp.protocol import run_protocol
from mulchwarp.protocols import tear

SPECIMEN = dict(width_m=0.02, length_m=0.04, slit_length_m=0.015, clamp_length_m=0.006)
SMALL_SPECIMEN = dict(width_m=0.012, length_m=0.024, slit_length_m=0.009, clamp_length_m=0.004)
COHESIVE = dict(bond_law="cohesive", cohesive_strength_Pa=5e6, fracture_energy_J_m2=2e4)
ELASTIC = dict(bond_law="elastic", bond_strength_Pa=5e6)
LAWS = {"elastic": ELASTIC, "cohesive": COHESIVE}
# A film the u = 1 mm lattice resolves (docs/tear.md, "A resolved tear"): separation stretch s_f = 9.7 mm = 9.7 u,
# peak strain F_0 / (k u) = 1.5, so the crack's neighbours barely soften; legs 20 mm wide (strain 0.27).
RESOLVED = dict(bond_law="cohesive", cohesive_strength_Pa=8.9e6, fracture_energy_J_m2=7.85e4)
RESOLVED_SPECIMEN = dict(width_m=0.04, length_m=0.04, slit_length_m=0.015, clamp_length_m=0.006, max_elongation=8.0)
RESOLVED_SMALL_SPECIMEN = dict(width_m=0.02, length_m=0.02, slit_length_m=0.008, clamp_length_m=0.003, max_elongation=10.0)


def run_case(spacing_m: float, law: dict, frames: int = 400, speedup: float = 50.0, specimen: dict | None = None) -> dict:
    """One reduced trouser tear; the numbers of the study."""
    spec = {**SPECIMEN, **(specimen or {})}
    cfg = tear.TearConfig(spacing_m=spacing_m, frames=frames, speedup=speedup, **spec, **law)
    setup = tear.build(cfg)
    res = run_protocol(setup.spec, tempfile.mkdtemp(prefix="tearstudy-"), progress=False)
    f, torn = res.column("force_N"), res.column("torn_length_m")
    remaining = cfg.length_m - cfg.slit_length_m
    window = (torn >= 0.2 * remaining) & (torn <= 0.8 * remaining)
    m = setup.model
    intact = res.final_state.bond_intact()
    mid_x = m.film.node_pos_m[m.film.bond_nodes].mean(axis=1)[:, 0]
    cut = (~intact) & (mid_x > cfg.slit_length_m)
    out = {
        "law": cfg.bond_law,
        "spacing_mm": spacing_m * 1e3,
        "nodes": m.node_count,
        "steps": res.steps,
        "wall_s": res.wall_s,
        "torn_mm": float(torn[-1] * 1e3),
        "mean_tear_force_N": float(f[window].mean()) if window.any() else None,
        "sawtooth_rel_std": float(f[window].std() / f[window].mean()) if window.any() else None,
        "bonds_broken_per_mm": float(cut.sum() / max(torn[-1] * 1e3, 1e-9)),
    }
    if cfg.bond_law == "cohesive":
        law_obj = m.bond_law
        budget = energy_budget(res, m, cut, intact, cfg, law_obj)
        # the energy the crack's bonds really dissipate in the model: 0.5 F_0 s_f each, from the law's own arrays
        out["dissipated_per_length_over_GcD"] = budget["broken_bonds"]
        leg = 4.0 / 3.0 * law_obj.stiffness_N_m * 0.5 * cfg.width_m  # E D w of a leg (compression lattice)
        out["predicted_tear_force_N"] = trouser_tear_force_N(law_obj.fracture_energy_J_m2, cfg.thickness_m, leg)
        out["energy_per_length_over_GcD"] = budget
    out["_force"] = (res.column("displacement_m").tolist(), f.tolist())
    return out


def energy_budget(res, model, cut, intact, cfg, law) -> dict:
    """Work of the grips and where it went, per unit tear length over G_c D (cohesive law; ``cut``: the crack's broken bonds)."""
    dissipated, stored = bond_energy_J(model, res.final_state)
    scale = max(float(res.column("torn_length_m")[-1]), 1e-12) * law.fracture_energy_J_m2 * cfg.thickness_m
    work = float(np.trapezoid(res.column("force_N"), res.column("displacement_m")))  # grip force x grip separation
    parts = {
        "grip_work": work,
        "broken_bonds": float(dissipated[cut].sum()),
        "damaged_intact_bonds": float(dissipated[intact].sum()),
        "stored_in_bonds": float(stored.sum()),
    }
    parts["dynamics"] = parts["grip_work"] - parts["broken_bonds"] - parts["damaged_intact_bonds"] - parts["stored_in_bonds"]
    return {k: v / scale for k, v in parts.items()}


def spacing_changes(rows: list[dict]) -> dict:
    """Mean tear force at each spacing relative to the next coarser one, per law."""
    out = {}
    for name in dict.fromkeys(r["law"] for r in rows):
        runs = sorted((r for r in rows if r["law"] == name and r["mean_tear_force_N"]), key=lambda r: -r["spacing_mm"])
        for coarse, fine in zip(runs, runs[1:]):
            out[f"{name} {coarse['spacing_mm']:g} -> {fine['spacing_mm']:g} mm"] = fine["mean_tear_force_N"] / coarse["mean_tear_force_N"] - 1.0
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spacings-mm", type=float, nargs="+", default=[1.0, 0.5])
    ap.add_argument("--laws", nargs="+", choices=sorted(LAWS), default=["elastic", "cohesive"])
    ap.add_argument("--length-mm", type=float, default=SPECIMEN["length_m"] * 1e3,
                    help="specimen length [mm] (default 40; 80 gives a 65 mm tear that reaches its steady state)")
    ap.add_argument("--width-mm", type=float, default=SPECIMEN["width_m"] * 1e3, help="specimen width [mm] (default 20: two 10 mm legs)")
    ap.add_argument("--max-elongation", type=float, help="grip separation / slit length at which to stop (default: enough to tear through)")
    ap.add_argument("--strength-mpa", type=float, default=5.0, help="sigma of both laws [MPa] (default 5)")
    ap.add_argument("--fracture-energy-j-m2", type=float, default=2e4, help="cohesive G_c [J/m^2] (default 2e4)")
    ap.add_argument("--resolved", action="store_true",
                    help="the resolved film (sigma 8.9 MPa, G_c 7.85e4 J/m^2) on a 40 x 40 mm trouser, cohesive law only")
    ap.add_argument("--out", help="folder for tear_mesh_study.png and .json (tear_mesh_study_resolved.* with --resolved)")
    args = ap.parse_args(argv)
    length_m = args.length_mm * 1e-3
    # a long specimen tears further than the default 400 % grip separation allows: let the grips run to the end
    through = max(4.0, 3.5 * (length_m - SPECIMEN["slit_length_m"]) / SPECIMEN["slit_length_m"])
    specimen = {"length_m": length_m, "width_m": args.width_mm * 1e-3, "max_elongation": args.max_elongation or through}
    laws = {"elastic": {**ELASTIC, "bond_strength_Pa": args.strength_mpa * 1e6},
            "cohesive": {**COHESIVE, "cohesive_strength_Pa": args.strength_mpa * 1e6, "fracture_energy_J_m2": args.fracture_energy_j_m2}}
    if args.resolved:
        specimen, laws, args.laws = dict(RESOLVED_SPECIMEN), {"cohesive": RESOLVED}, ["cohesive"]
    rows = []
    for name in args.laws:
        for u in args.spacings_mm:
            r = run_case(u * 1e-3, laws[name], specimen=specimen)
            rows.append(r)
            print(json.dumps({k: v for k, v in r.items() if not k.startswith("_")}), flush=True)
    for key, value in spacing_changes(rows).items():
        print(f"mean tear force, {key}: {100 * value:+.1f} %", flush=True)
    if args.out:
        from pathlib import Path

        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(args.laws), figsize=(5.5 * len(args.laws), 4), sharey=False, layout="constrained", squeeze=False)
        for ax, name in zip(axes[0], args.laws):
            for r in (r for r in rows if r["law"] == name):
                d, f = r["_force"]
                ax.plot(np.asarray(d) * 1e3, f, lw=0.9, label=f"u = {r['spacing_mm']:g} mm, mean {r['mean_tear_force_N']:.3g} N")
            pred = next((r.get("predicted_tear_force_N") for r in rows if r["law"] == name), None)
            if pred:
                ax.axhline(pred, color="k", ls=":", label=f"predicted from G_c: {pred:.3g} N")
            ax.set_title(f"{name} bonds" + (": sigma 8.9 MPa, G_c 7.85e4 J/m^2, 40 x 40 mm trouser" if args.resolved else ""), fontsize=10)
            ax.set_xlabel("grip separation [mm]")
            ax.set_ylabel("tear force [N]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        Path(args.out).mkdir(parents=True, exist_ok=True)
        stem = "tear_mesh_study_resolved" if args.resolved else "tear_mesh_study"
        fig.savefig(Path(args.out) / f"{stem}.png", dpi=120)
        rows_out = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
        (Path(args.out) / f"{stem}.json").write_text(json.dumps({"runs": rows_out, "change_with_spacing": spacing_changes(rows)}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
