"""The soil's pair kernel of this checkout against another checkout's, in one process, on the same state.

On a VM whose speed moves from minute to minute, two runs made one after the other cannot tell a 10 % change apart.
This loads the other checkout's ``kernels`` package beside this one, captures ``launches`` launches of each
``soil_pair_forces`` on the same arrays (the histories written to spare copies, so both do the same work every
time) and replays the two graphs alternately ``rounds`` times; it prints the best time of each and the median of the
paired ratios (docs/soil.md, "The contact law's arithmetic"). One thread.

    git worktree add /tmp/old REV                                 # the checkout to compare against
    python tools/ab_soil_pairs.py --other /tmp/old/kernels        # the bench's settled 20,000-particle bed
    python tools/ab_soil_pairs.py --other /tmp/old/kernels --scene pickup --steps-before 15000
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import platform
import sys
import time

import numpy as np
import warp as wp

from mulchwarp import kernels

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench import soil_bed_setup  # noqa: E402


def load_other_kernels(folder: str):
    """The ``soil`` module of another checkout's ``kernels`` package (imported as ``other_kernels``)."""
    init = os.path.join(folder, "__init__.py")
    if not os.path.isfile(init):
        raise SystemExit(f"--other: {folder} is not a kernels package (no __init__.py)")
    spec = importlib.util.spec_from_file_location("other_kernels", init, submodule_search_locations=[folder])
    module = importlib.util.module_from_spec(spec)
    sys.modules["other_kernels"] = module
    spec.loader.exec_module(module)
    return importlib.import_module("other_kernels.soil")


def scene_state(scene: str, count: int, steps_before: int):
    """(model, state, dt) of the bench's settled bed in its box, or of the default pickup, ``steps_before`` steps in."""
    if scene == "pickup":
        from mulchwarp.protocols import pickup

        setup = pickup.build(pickup.PickupConfig(threads=1, frames=40), log=lambda *a: None)
        model, solver, state, dt, control = setup.model, setup.solver, setup.spec.initial_state, setup.spec.dt_s, setup.control
    else:
        _, model, solver, state, control, dt = soil_bed_setup(count, "cpu")
    solver.advance(state, control, dt, max(1, int(steps_before)))
    return model, state, dt


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--other", required=True, metavar="DIR", help="the other checkout's kernels/ folder")
    ap.add_argument("--scene", choices=["bed", "pickup"], default="bed", help="the bench's settled bed (default) or the default pickup")
    ap.add_argument("--count", type=int, default=20000, help="the bed's particles (default 20000)")
    ap.add_argument("--steps-before", type=int, default=200, metavar="N", help="steps run before timing (default 200)")
    ap.add_argument("--rounds", type=int, default=40, help="alternate replays of each graph (default 40)")
    ap.add_argument("--launches", type=int, default=40, help="launches per graph (default 40)")
    args = ap.parse_args(argv)
    other = load_other_kernels(os.path.abspath(args.other))
    model, state, dt = scene_state(args.scene, args.count, args.steps_before)
    sm = model.soil
    p = sm.soil.count
    this_pair = sm.soil_soil
    other_pair = other.ContactPair()
    for name in other.ContactPair.vars:  # the other's fields: those they share, and what a newer one derives
        if name in kernels.soil.ContactPair.vars:
            setattr(other_pair, name, getattr(this_pair, name))
        else:
            raise SystemExit(f"the other checkout's ContactPair has a field this one lacks: {name}")
    outs = [wp.zeros(p, dtype=wp.vec3d), wp.zeros(p, dtype=wp.vec3d), wp.zeros(p, dtype=wp.float64), wp.zeros(p, dtype=wp.float64),
            wp.clone(state.soil_hist_t), wp.clone(state.soil_hist_r)]  # fmt: skip

    def graph(kernel, pair):
        inputs = [0, 2, float(dt), sm.radius, sm.mass, sm.fixed, state.soil_pos, state.soil_vel, state.soil_omega,
                  state.soil_nbr.shape[0] // p, state.soil_nbr, state.soil_hist_t, state.soil_hist_r, pair]  # fmt: skip
        with wp.ScopedCapture(device="cpu", force_module_load=True) as cap:
            for _ in range(args.launches):
                wp.launch(kernel, dim=p, inputs=inputs, outputs=outs, device="cpu")
        wp.capture_launch(cap.graph)
        return cap.graph

    graphs = {"this": graph(kernels.soil.soil_pair_forces, this_pair), "other": graph(other.soil_pair_forces, other_pair)}
    times = {k: [] for k in graphs}
    for _ in range(args.rounds):
        for k, g in graphs.items():
            t0 = time.perf_counter()
            wp.capture_launch(g)
            times[k].append(1e3 * (time.perf_counter() - t0) / args.launches)
    ratio = np.array(times["other"]) / np.array(times["this"])
    print(f"{args.scene}: {p} particles, {platform.processor() or platform.machine()}, Warp {wp.__version__}, one thread")
    print(f"best: this {min(times['this']):.3f} ms, other {min(times['other']):.3f} ms per launch "
          f"(other / this {min(times['other']) / min(times['this']):.3f})")
    print(f"paired ratios other / this: median {np.median(ratio):.3f}, range {ratio.min():.3f}-{ratio.max():.3f} over {args.rounds} rounds")


if __name__ == "__main__":
    main()
