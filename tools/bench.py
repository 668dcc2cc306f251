"""Benchmark: solver steps per second and ns per node-step for film strips of growing size.

    python tools/bench.py                      # cpu (and cuda:0 when present), 2.5k / 40k / 250k nodes
    python tools/bench.py --devices cpu --sizes 2481 --seconds 5
    python tools/bench.py --bond-law elastoplastic
    python tools/bench.py --sizes 2481 --contact   # + the puncture film with and without the probe in contact
    python tools/bench.py --protocol tensile       # whole default runs: wall time to answer (see below)
    python tools/bench.py --protocol tensile tear --protocol-args "--pace-max 1" --repeat 3
    python tools/bench.py --soil 20000 --devices cpu    # a settled bed: particle-steps/s
    python tools/bench.py --devices cpu --reference numba   # + a hand-written numba loop of the same step

``--reference numba`` times ``tools/numba_reference.py`` next to each cpu case: the same
float64 step (elastic bonds, then semi-implicit Euler with Cundall damping and clamp locks)
as one single-core numba loop, started from the same state (optional ``bench`` extra:
``pip install ".[bench]"``). The loop's positions after the warm-up are compared bit for bit
with the solver's, so the row says when the two are not the same step.

Each case is the paper's symmetric strip (u = 1 mm, k = 43.3 N/m, tension-only
bonds), 20 mm wide and as long as needed for the node count, clamped like the
tensile test and pulled at 1 m/s with Cundall damping 0.2, stepped through
Solver.advance (captured graphs of 50 steps). The strip is pre-stretched by 1%
so the bond kernel does its full work (an unloaded tension-only bond returns
early). Timing covers advance() plus a final synchronize.

``--soil N ...`` times a settled soil bed of about N particles (r 1.5 mm +- 10 %, E 1e7 Pa,
mu 0.5, rolling resistance 0.1, restitution 0.5, in a box of planes as wide as it is 2.5 x
deep; poured and settled once, kept in ``MULCHWARP_CACHE_DIR``): particle-steps per second
over ``--seconds`` of stepping, gravity on; ``--threads 1 2`` compares one thread with the particle
pairs split over two (:class:`mulchwarp.partition.SoilPairStepper`, bit-identical).

``--protocol NAME ...`` times whole default runs as a user starts them (``mulchwarp NAME
--out <tmp> --quiet`` in a fresh process, USD written, kernels already in Warp's cache):
wall time to answer, steps, stepping time and steps/s from the run's summary.json, min and
median over ``--repeat`` runs. ``--protocol-args`` adds flags to every run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import warp as wp

import mulchwarp as mw


def strip_for_nodes(nodes: int, width_m: float = 0.02, spacing_m: float = 1e-3):
    """Symmetric strip of width W whose length gives about ``nodes`` nodes."""
    ny = int(round(width_m / spacing_m))
    per_column = (ny + 1) + ny  # grid column + centre column
    nx = max(1, int(round((nodes - (ny + 1)) / per_column)))
    return mw.rectangle_film(width_m, nx * spacing_m, spacing_m, "symmetric")


LAWS = {
    "elastic": lambda: mw.ElasticBond(43.3, 1e9),
    "elastoplastic": lambda: mw.ElastoplasticBond(43.3, yield_force_N=43.3 * 1e-3 * 0.005, hardening_stiffness_N_m=4.33),
    "viscoelastic": lambda: mw.ViscoelasticBond(43.3, damping_N_s_m=1e-6, maxwell_stiffness_N_m=20.0, maxwell_time_s=1e-3),
}


def bench_case(nodes: int, device: str, seconds: float, graph_steps: int = 50, law: str = "elastic", reference: str | None = None,
               threads: int = 1) -> dict:  # fmt: skip
    film = strip_for_nodes(nodes)
    length = film.bounds_m[1, 0]
    b = mw.ModelBuilder(film, mw.FilmMaterial(), LAWS[law]())
    b.add_clamp("fixed", film.nodes_in_box(hi=(0.0, None, None)))
    b.add_clamp("moving", film.nodes_in_box(lo=(length, None, None)))
    model = b.finalize(device)
    solver = mw.Solver(model, damping=0.2, graph_steps=graph_steps, threads=threads)
    state, control = model.state(), model.control()
    p = film.node_pos_m.copy()
    p[:, 0] *= 1.01
    state.node_pos.assign(p)
    control.set_clamp_velocity("moving", (1.0, 0.0, 0.0))
    dt = 0.9 * solver.stable_dt_s
    loop = None
    if reference == "numba":
        from numba_reference import ReferenceLoop

        loop = ReferenceLoop(model, state, control, damping=0.2)
    solver.advance(state, control, dt, 2 * graph_steps)  # compile, capture, warm up
    wp.synchronize_device(model.device)
    ref = None
    if loop is not None:
        ref = time_reference(loop, dt, 2 * graph_steps, seconds, state.node_pos.numpy())
    chunk = graph_steps
    steps = 0
    t0 = time.perf_counter()
    while True:
        solver.advance(state, control, dt, chunk)
        steps += chunk
        if steps % (20 * chunk) == 0 or chunk >= 1000:
            wp.synchronize_device(model.device)
            if time.perf_counter() - t0 > seconds:
                break
    wp.synchronize_device(model.device)
    wall = time.perf_counter() - t0
    solver.measure(state)  # raises if the benchmark diverged
    return {
        "law": law,
        "device": device,
        "threads": solver.threads,
        "nodes": model.node_count,
        "bonds": model.bond_count,
        "steps": steps,
        "steps_per_s": steps / wall,
        "node_steps_per_s": steps * model.node_count / wall,
        "ns_per_node_step": 1e9 * wall / (steps * model.node_count),
        "reference": ref,
    }


def time_reference(loop, dt: float, warmup_steps: int, seconds: float, solver_pos: np.ndarray) -> dict:
    """Steps/s of the hand-written loop from the same start; ``same_step``: bit-identical to the solver after the warm-up."""
    loop.advance(dt, warmup_steps)  # compiles (numba caches it), and the comparison point
    same = bool(np.array_equal(loop.pos, solver_pos))
    steps, chunk, t0 = 0, 1000, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        loop.advance(dt, chunk)
        steps += chunk
    wall = time.perf_counter() - t0
    return {"steps_per_s": steps / wall, "same_step": same}


def bench_puncture(device: str, seconds: float, probe: bool, probe_diameter_m: float = 3.2e-3) -> dict:
    """The ASTM F1306 film (34.9 mm opening, compression bonds) with the probe pressed 3 mm into it and timed while it
    travels on to 4 mm, or the same number of steps without a probe. The window is fixed in travel, not in wall time:
    a faster contact stage would otherwise be timed deeper into the film, with more of it in contact."""
    from mulchwarp.protocols import puncture

    cfg = puncture.PunctureConfig(device=device, compression=True, probe_diameter_m=probe_diameter_m)
    setup = puncture.build(cfg)
    model, solver, control = setup.model, setup.solver, setup.control
    if not probe:
        solver.constraints = []  # the same film and ring, no contact stage
    state = model.state()
    v = setup.spec.body_velocity_m_s["probe"]
    control.set_body_motion("probe", velocity_m_s=v)
    dt = setup.spec.dt_s
    pre = int(3e-3 / abs(v[2]) / dt)  # 3 mm of probe travel: the film is loaded and in contact
    if not probe:  # deflect the film the same way by hand: a cone under the probe position
        p = model.film.node_pos_m.copy()
        centre = p[:, :2].mean(axis=0)
        radius = np.linalg.norm(p[:, :2] - centre, axis=1)
        a = 0.5 * cfg.opening_diameter_m
        p[:, 2] = -3e-3 * np.clip(1.0 - radius / a, 0.0, 1.0)
        state.node_pos.assign(p)
    else:
        solver.advance(state, control, dt, pre)
    wp.synchronize_device(model.device)
    window = int(1e-3 / abs(v[2]) / dt)  # 1 mm more of probe travel (~7k steps)
    steps, t0 = 0, time.perf_counter()
    while steps < window:
        solver.advance(state, control, dt, 200)
        steps += 200
    wp.synchronize_device(model.device)
    wall = time.perf_counter() - t0
    return {"case": "puncture film " + ("with the probe in contact" if probe else "without a probe"), "device": device,
            "nodes": model.node_count, "bonds": model.bond_count, "steps_per_s": steps / wall,
            "node_steps_per_s": steps * model.node_count / wall}  # fmt: skip


def bench_bed_path(count: int):
    """Where the settled bed of about ``count`` particles is cached (``MULCHWARP_CACHE_DIR``, as the protocols)."""
    from pathlib import Path

    return Path(os.environ.get("MULCHWARP_CACHE_DIR", Path.home() / ".cache" / "mulchwarp")) / f"bench_bed_{int(count)}.npz"


def soil_bed_for(count: int, device: str):
    """A settled bed of about ``count`` particles (poured once, cached)."""
    from mulchwarp.soil import ContactPair
    from mulchwarp.soilbed import BedSpec, load_bed, pour_bed

    pair = ContactPair(restitution=0.5, friction=0.5, rolling_friction=0.1)
    volume = count * 4.0 / 3.0 * np.pi * 1.5e-3**3 * 1.01 / 0.58
    depth = (volume / 6.25) ** (1.0 / 3.0)  # a box 2.5 depths wide each way
    spec = BedSpec(2.5 * depth, 2.5 * depth, depth, soil_soil=pair, soil_body=pair, settle_time_s=1.0, count=int(count))
    cache = bench_bed_path(count)
    if cache.exists():
        return load_bed(cache)
    t0 = time.perf_counter()
    bed = pour_bed(spec, device=device)
    print(f"poured and settled {count} particles in {time.perf_counter() - t0:.0f} s (cached in {cache})", flush=True)
    cache.parent.mkdir(parents=True, exist_ok=True)
    bed.save(cache)
    return bed


def soil_bed_setup(count: int, device: str, threads: int = 1) -> tuple:
    """(bed, model, solver, state, control, dt) of the settled bed of about ``count`` particles in its box of walls,
    under gravity, at 0.9 of its stable step (nothing stepped yet)."""
    from mulchwarp.soilbed import box_walls

    bed = soil_bed_for(count, "cpu")
    b = mw.ModelBuilder(None)
    b.add_soil(bed.soil())
    box_walls(b, bed.spec.length_m, bed.spec.width_m)
    model = b.finalize(device)
    solver = mw.Solver(model, gravity_m_s2=(0.0, 0.0, -9.81), threads=threads if wp.get_device(device).is_cpu else 1)
    return bed, model, solver, model.state(), model.control(), 0.9 * model.stable_time_step()


def bench_soil(count: int, device: str, seconds: float, threads: int = 1) -> dict:
    bed, model, solver, state, control, dt = soil_bed_setup(count, device, threads)
    solver.advance(state, control, dt, 200)  # compile, capture, let the fresh contact springs load
    wp.synchronize_device(device)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        solver.advance(state, control, dt, 500)
        steps += 500
    wp.synchronize_device(device)
    wall = time.perf_counter() - t0
    listed = state.soil_nbr.numpy().reshape(model.soil.count, -1)
    return {"device": device, "threads": solver.threads, "particles": model.soil.count, "steps_per_s": steps / wall, "particle_steps_per_s": steps * model.soil.count / wall,
            "dt_s": dt, "porosity": bed.stats["porosity"], "rebuilds": solver.soil.rebuilds, "steps": steps,
            "mean_listed": float((listed >= 0).sum(axis=1).mean())}  # fmt: skip


def bench_protocol(name: str, extra: list, repeat: int) -> dict:
    """Wall time to answer of ``mulchwarp NAME`` (a fresh process each time) and the run's own step counts."""
    walls, summaries = [], []
    for _ in range(max(1, repeat)):
        with tempfile.TemporaryDirectory(prefix=f"bench-{name}-") as tmp:
            cmd = [sys.executable, "-c", "import sys; from mulchwarp.cli import main; sys.exit(main())", name, "--out", os.path.join(tmp, "run"),
                   "--quiet", *extra]  # fmt: skip
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            if proc.returncode != 0:
                raise SystemExit(f"{' '.join(map(shlex.quote, cmd[3:]))} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
            with open(os.path.join(tmp, "run", "summary.json")) as fh:
                summaries.append(json.load(fh))
    s = summaries[int(np.argmin(walls))]
    return {"protocol": name, "args": " ".join(extra), "wall_min_s": min(walls), "wall_median_s": statistics.median(walls),
            "steps": int(s["steps"]), "stepping_s": float(s["wall_time_s"]), "steps_per_s": float(s["steps_per_second"]),
            "nodes": int(s.get("nodes", 0)), "device": s.get("device", "")}  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2481, 40000, 250000], help="target node counts")
    parser.add_argument("--devices", nargs="+", default=None, help="Warp devices (default: cpu, and cuda:0 if present)")
    parser.add_argument("--seconds", type=float, default=5.0, help="timed seconds per case")
    parser.add_argument("--bond-law", choices=sorted(LAWS), default="elastic", help="bond law (default: the paper's elastic law)")
    parser.add_argument("--contact", action="store_true", help="also time the puncture film with and without the probe in contact")
    parser.add_argument("--protocol", nargs="+", default=None, metavar="NAME",
                        help="time whole default runs of these protocols instead of the step benchmark (wall time to answer)")
    parser.add_argument("--protocol-args", default="", help="extra flags for every --protocol run, e.g. \"--pace-max 1\"")
    parser.add_argument("--repeat", type=int, default=1, help="--protocol runs per protocol (min and median reported)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1], choices=[1, 2],
                        help="CPU threads per step (2: two halves of the film, or the soil's particle pairs in two ranges; bit-identical; "
                             "default 1); several to compare")
    parser.add_argument("--reference", choices=["numba"], default=None,
                        help="also time a hand-written single-core loop of the same step on the cpu cases (needs numba: the bench extra)")
    parser.add_argument("--soil", type=int, nargs="+", default=None, metavar="N",
                        help="time settled soil beds of about N particles instead (particle-steps/s)")
    args = parser.parse_args(argv)
    if args.reference == "numba":
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from numba_reference import HAVE_NUMBA

        if not HAVE_NUMBA:
            parser.error('--reference numba: numba is not installed (pip install ".[bench]" or pip install numba)')
        if args.bond_law != "elastic":
            parser.error(f"--reference numba: the loop has the elastic law only, not --bond-law {args.bond_law}")
    if args.soil:
        wp.config.log_level = wp.LOG_ERROR
        wp.init()
        devices = args.devices or (["cpu"] + (["cuda:0"] if wp.is_cuda_available() else []))
        print(f"machine: {platform.machine()} {platform.processor()} ({os.cpu_count()} cores), {platform.system()} {platform.release()}")
        print(f"python {platform.python_version()}, warp {wp.config.version}, mulchwarp {mw.__version__}")
        print(f"{'device':8} {'threads':>7} {'particles':>9} {'steps/s':>9} {'particle-steps/s':>17} {'listed/particle':>16} {'rebuilds':>9}")
        for d in devices:
            for n in args.soil:
                for threads in args.threads if wp.get_device(d).is_cpu else [1]:
                    r = bench_soil(n, d, args.seconds, threads)
                    print(f"{r['device']:8} {r['threads']:7d} {r['particles']:9d} {r['steps_per_s']:9.0f} {r['particle_steps_per_s']:17.3e} "
                          f"{r['mean_listed']:16.1f} {r['rebuilds']:9d}", flush=True)  # fmt: skip
        return 0
    if args.protocol:
        from mulchwarp.protocols import PROTOCOLS

        unknown = [p for p in args.protocol if p not in PROTOCOLS]
        if unknown:
            parser.error(f"--protocol: unknown {unknown}; choose from {sorted(PROTOCOLS)}")
        print(f"machine: {platform.machine()} {platform.processor()} ({os.cpu_count()} cores), {platform.system()} {platform.release()}")
        print(f"python {platform.python_version()}, mulchwarp {mw.__version__}")
        print(f"{'protocol':10} {'args':18} {'wall min':>9} {'median':>8} {'steps':>9} {'stepping':>9} {'steps/s':>9}  device")
        for name in args.protocol:
            r = bench_protocol(name, shlex.split(args.protocol_args), args.repeat)
            print(f"{r['protocol']:10} {r['args'][:18]:18} {r['wall_min_s']:8.1f}s {r['wall_median_s']:7.1f}s {r['steps']:9d} "
                  f"{r['stepping_s']:8.1f}s {r['steps_per_s']:9.0f}  {r['device']}", flush=True)  # fmt: skip
        return 0
    wp.config.log_level = wp.LOG_ERROR
    wp.init()
    devices = args.devices or (["cpu"] + (["cuda:0"] if wp.is_cuda_available() else []))
    print(f"machine: {platform.machine()} {platform.processor()} ({os.cpu_count()} cores), {platform.system()} {platform.release()}")
    print(f"python {platform.python_version()}, warp {wp.config.version}, mulchwarp {mw.__version__}")
    for d in devices:
        print(f"device {d}: {wp.get_device(d).name}")
    print()
    print(f"bond law: {args.bond_law}")
    ref_head = f" {'numba steps/s':>14} {'warp/numba':>11} {'same step':>10}" if args.reference else ""
    print(f"{'device':8} {'threads':>7} {'nodes':>8} {'bonds':>8} {'steps/s':>10} {'node-steps/s':>14} {'ns/node-step':>13}{ref_head}")
    for d in devices:
        for n in args.sizes:
            for th in args.threads if d == "cpu" else [1]:
                r = bench_case(n, d, args.seconds, law=args.bond_law, reference=args.reference if d == "cpu" and th == 1 else None,
                               threads=th)  # fmt: skip
                line = (f"{r['device']:8} {r['threads']:7d} {r['nodes']:8d} {r['bonds']:8d} {r['steps_per_s']:10.0f} {r['node_steps_per_s']:14.3e} "
                        f"{r['ns_per_node_step']:13.1f}")  # fmt: skip
                if r["reference"]:
                    q = r["reference"]
                    line += f" {q['steps_per_s']:14.0f} {r['steps_per_s'] / q['steps_per_s']:11.2f} {'yes' if q['same_step'] else 'NO':>10}"
                print(line, flush=True)
    if args.contact:
        print()
        for d in devices:
            rows = [bench_puncture(d, args.seconds, probe) for probe in (False, True)]
            for r in rows:
                print(f"{r['device']:8} {r['case']:45} {r['nodes']:6d} nodes {r['steps_per_s']:8.0f} steps/s {r['node_steps_per_s']:10.3e} node-steps/s")
            print(f"{d}: with / without probe = {rows[1]['steps_per_s'] / rows[0]['steps_per_s']:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
