"""The lifting-cylinder angle of repose in mulchwarp and in YADE, from the same settled fill (issue 12).

    python tools/yade_repose.py                        # mu 0.5, no rolling resistance (YADE's plain Hertz-Mindlin has none)
    python tools/yade_repose.py --soil-friction 0.8

Needs YADE on the PATH (Debian: ``apt-get install yade``). mulchwarp's ``repose`` scene is built
as ``mulchwarp repose`` builds it (30 mm tube, 40 mm fill, rough base of fixed grains, 20 mm/s
lift; ``--soil-rolling 0`` here), its settled fill is written out, and YADE 2023.02a runs the
same test from those positions (``tools/yade_repose_run.py``: the tube as facets on the inner
radius, lifted by a TranslationEngine, Hertz-Mindlin with the same E, Poisson, density,
friction and restitution, the same dt). Both heaps are measured by the same fit
(``mulchwarp.protocols.repose.heap_on_base``). mulchwarp's own run is ``mulchwarp repose``'s,
written to a temporary run folder.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from yade_side_by_side import yade_script  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--soil-friction", type=float, default=0.5)
    parser.add_argument("--soil-restitution", type=float, default=0.5)
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    from mulchwarp.protocols import repose

    cfg = repose.ReposeConfig(soil_friction=args.soil_friction, soil_rolling_friction=0.0, soil_restitution=args.soil_restitution)
    setup = repose.build(cfg)
    model, spec = setup.model, setup.spec
    soil = model.soil.soil
    pos0 = spec.initial_state.soil_pos.numpy()
    radii, fixed = soil.radii_m, soil.fixed
    tube = model.bodies.bodies[[b.name for b in model.bodies.bodies].index("tube")]
    verts = np.asarray(tube.shape.mesh.vertices)
    a = 0.5 * cfg.cylinder_diameter_m
    bottom, height = float(verts[:, 2].min()), float(np.ptp(verts[:, 2]))
    speed = cfg.lift_speed_m_s * cfg.speedup
    with tempfile.TemporaryDirectory(prefix="yade-repose-") as tmp:
        scene, out = os.path.join(tmp, "scene.txt"), os.path.join(tmp, "out.txt")
        with open(scene, "w") as fh:
            m = soil.material
            fh.write(f"{cfg.soil_friction!r} {cfg.soil_restitution!r} {m.youngs_modulus_Pa!r} {m.poisson_ratio!r} {m.density_kg_m3!r}\n")
            fh.write(f"{a!r} {height!r} {bottom!r} {speed!r} {cfg.settle_time_s!r} {float(spec.dt_s)!r}\n")
            for (x, y, z), r, f in zip(pos0, radii, fixed):
                fh.write(f"{float(x)!r} {float(y)!r} {float(z)!r} {float(r)!r} {int(f)}\n")
        t0 = time.perf_counter()
        proc = yade_script("yade_repose_run.py", scene, out)
        if proc.returncode != 0 or not os.path.exists(out):
            raise SystemExit(f"yade failed (exit {proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
        yade_wall = time.perf_counter() - t0
        line = re.search(r"yade repose: .*", proc.stdout)
        rows = np.loadtxt(out)
        yade = repose.heap_on_base(rows[:, :3], rows[:, 3], rows[:, 4] == 0)  # measured as mulchwarp's summary measures it
        t0 = time.perf_counter()
        ours = repose.run(cfg, out_dir=os.path.join(tmp, "mulchwarp"), write_usd=False, progress=False)
        ours_wall = time.perf_counter() - t0
    print(f"lifting cylinder: {int((~fixed).sum())} free particles on {int(fixed.sum())} fixed, mu {cfg.soil_friction:g}, "
          f"mu_r 0, e {cfg.soil_restitution:g}, E {soil.material.youngs_modulus_Pa:g} Pa, dt {spec.dt_s:.3e} s")
    print(line[0] if line else "")
    print(f"{'code':22} {'angle':>8} {'heap height':>12} {'heap radius':>12} {'fit rms':>8} {'wall':>7}")
    for name, r, w in (("YADE 2023.02a -j1", yade, yade_wall), ("mulchwarp (warp cpu)", ours, ours_wall)):
        print(f"{name:22} {r['angle_deg']:7.1f}d {1e3 * r['heap_height_m']:10.1f}mm {1e3 * r['heap_radius_m']:10.1f}mm "
              f"{1e3 * r['fit_rms_m']:6.2f}mm {w:6.0f}s")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
