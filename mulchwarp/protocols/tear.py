"""The paper's virtual trouser tear test (section 6.2; GB/T 16578-2008, like ISO 6383-1).

Specimen (GB/T 16578.1 / ISO 6383-1 trouser): L = 150 mm along x, W = 50 mm
along y, a slit along the middle of the width (y = W/2) from the short end
x = 0 to x = 75 mm. The slit really separates the legs: the nodes on it are
split, no bond crosses it. Each leg is clamped over 30 mm at its end
(0 <= x <= 30 mm, all DOFs); the upper leg (y > W/2) moves along +z and the
lower leg along -z, each at half the standard separation speed (200 mm/min in
all, times the speed-up), so the clamps separate at 200 mm/min like the grips
of the test machine and the legs fold out of the plane as in the real test. The
rest of the film is free in 3D, gravity off.

Elongation = clamp separation / slit length (75 mm); the summary also gives the
tear elongation against the specimen length (150 mm). The torn length is how
far beyond the slit tip the farthest broken bond lies (along x).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np

from ..config import FilmRunConfig
from ..errors import InputError, require_finite_positive
from ..fields import MM, MM_PER_MIN, param
from ..film import rectangle_film
from ..outputs import pick_frames, plot_broken_bonds, plot_curve, plot_morphology
from ..protocol import ProtocolSetup, ProtocolSpec, common_summary, compare_reference
from . import Protocol, register

log = logging.getLogger(__name__)

STANDARD_SPEED_M_S = 200e-3 / 60.0  # GB/T 16578: 200 mm/min grip separation


@dataclasses.dataclass(frozen=True)
class TearConfig(FilmRunConfig):
    """Trouser tear inputs (SI); defaults: ISO 6383-1 specimen, paper's film, tension-only bonds."""

    width_m: float = param(0.05, "--width-mm", MM, "specimen width W [mm] (default 50)", kind="positive", group="protocol")
    length_m: float = param(0.15, "--length-mm", MM, "specimen length L [mm] (default 150)", kind="positive", group="protocol")
    slit_length_m: float = param(0.075, "--slit-mm", MM, "slit length [mm] (default 75)", kind="positive", group="protocol")
    clamp_length_m: float = param(0.03, "--clamp-mm", MM, "clamped length of each leg [mm] (default 30)", kind="positive", group="protocol")
    # The tear path of the default specimen is a bifurcation: compression bonds tear straight at dt <= 0.79 x the
    # stable limit (the round-1 step) and turn 45 degrees at 0.83 x and 0.9 x (docs/tear.md); keep the round-1 step.
    dt_safety: float = param(0.79, None, 1.0, "dt = dt_safety x the stable limit when dt_s is not given (tear: 0.79, see docs/tear.md)",
                             group="numerics")  # fmt: skip
    # Time to answer (docs/tear.md): speed-up 100 is within 1.1 % of a 10 x slower run on the default specimen, and
    # the crossheads approach 8 x faster until the legs first carry a preload (the first ~95 mm of a 317 mm run).
    speedup: float = param(100.0, "--speedup", 1.0, "loading speed-up factor over the standard speed (tear default 100)",
                           kind="positive", group="numerics")  # fmt: skip
    approach_pace: float = param(8.0, "--approach-pace", 1.0, "load this many times faster until the legs first carry a "
                                 "preload (5 % of a bond's breaking force), as a test machine's crosshead approaches (tear "
                                 "default 8; 1: off)", kind="positive", group="numerics")  # fmt: skip
    pull_speed_m_s: float = param(STANDARD_SPEED_M_S, "--speed-mm-min", MM_PER_MIN,
                                  "grip separation speed [mm/min] (default 200), before --speedup", kind="positive", group="protocol")
    max_elongation: float = param(5.0, "--max-elongation", 1.0, "stop at this clamp separation / slit length (default 5)",
                                  kind="positive", group="protocol")
    # Evidence (docs/tear.md): bonds that carry compression tear along the slit line;
    # tension-only bonds turn the crack away from it. The real film tears along the slit.
    compression: bool = param(True, None, None, "bonds also carry compression (default for the tear: True)", kind="bool")

    def __post_init__(self):
        super().__post_init__()
        require_finite_positive("width_m", self.width_m, "m")
        require_finite_positive("length_m", self.length_m, "m")
        require_finite_positive("slit_length_m", self.slit_length_m, "m")
        require_finite_positive("clamp_length_m", self.clamp_length_m, "m")
        require_finite_positive("pull_speed_m_s", self.pull_speed_m_s, "m/s")
        require_finite_positive("max_elongation", self.max_elongation)
        if self.slit_length_m >= self.length_m:
            raise InputError(f"slit_length_m must be < length_m = {self.length_m:g} m, got {self.slit_length_m:g}")
        if self.clamp_length_m >= self.slit_length_m:
            raise InputError(f"clamp_length_m must be < slit_length_m = {self.slit_length_m:g} m, got {self.clamp_length_m:g}")
        cells = self.width_m / self.spacing_m
        if abs(cells / 2 - round(cells / 2)) > 1e-9:
            raise InputError(f"width_m / spacing_m must be an even number of cells so the slit lies on a grid line, got {cells:g}")


TearSetup = ProtocolSetup  # what build() returns


def build(config: TearConfig | None = None) -> TearSetup:
    """Build the slit specimen, the leg clamps, model, solver and protocol spec (nothing runs)."""
    cfg = config or TearConfig()
    y_slit = 0.5 * cfg.width_m
    film = rectangle_film(cfg.width_m, cfg.length_m, cfg.spacing_m, cfg.topology).cut((0.0, y_slit), (cfg.slit_length_m, y_slit))
    builder = cfg.model_builder(film, cfg.width_m)
    upper, lower = leg_nodes(film, cfg)
    builder.add_clamp("upper_leg", upper, "xyz")
    builder.add_clamp("lower_leg", lower, "xyz")
    model = builder.finalize(cfg.device)
    solver, dt = cfg.solver_and_dt(model)
    v = 0.5 * cfg.pull_speed_m_s * cfg.speedup
    tracker = TearTracker(film, cfg)
    spec = ProtocolSpec(
        name="tear",
        model=model,
        solver=solver,
        control=model.control(),
        pull_clamp="upper_leg",
        anchor_clamp="lower_leg",
        clamp_velocity_m_s={"upper_leg": (0.0, 0.0, v), "lower_leg": (0.0, 0.0, -v)},
        gauge_length_m=cfg.slit_length_m,
        dt_s=dt,
        max_elongation=cfg.max_elongation,
        frame_count=cfg.frames,
        pace_max=cfg.pace_max,
        approach_pace=cfg.approach_pace,
        # after the legs part: 10 elastic-wave transits of the slit length (9 ms, 1.9k steps) show the force fall to
        # zero and the legs spring back; the protocols' default 50 kept 15 mm of flat zero force (9.4k steps, 6 %)
        tail_wave_transits=10.0,
        usd_every=cfg.usd_every,
        columns={"torn_length_m": tracker.torn_length, "tear_deviation_m": tracker.deviation},
    )
    return ProtocolSetup(cfg, film, model, solver, spec.control, spec)


def leg_nodes(film, cfg: TearConfig):
    """Clamped nodes of the upper (y > W/2) and lower (y < W/2) leg: 0 <= x <= clamp length."""
    y_slit = 0.5 * cfg.width_m
    tol = 1e-6 * cfg.spacing_m
    # Split slit nodes coincide: assign each node on the slit line by the facets that use it.
    side = np.zeros(film.node_count)
    centroid_y = film.node_pos_m[film.facet_nodes, 1].mean(axis=1)
    np.add.at(side, film.facet_nodes.ravel(), np.repeat(np.sign(centroid_y - y_slit), 3))
    y = film.node_pos_m[:, 1]
    up = (y > y_slit + tol) | ((np.abs(y - y_slit) <= tol) & (side > 0))
    in_clamp = film.node_pos_m[:, 0] <= cfg.clamp_length_m + tol
    return np.flatnonzero(in_clamp & up), np.flatnonzero(in_clamp & ~up)


class TearTracker:
    """Torn length beyond the slit tip and lateral deviation of the tear path (rest coordinates)."""

    def __init__(self, film, cfg: TearConfig):
        mid = film.node_pos_m[film.bond_nodes].mean(axis=1)
        self.x_beyond = mid[:, 0] - cfg.slit_length_m
        self.dy = np.abs(mid[:, 1] - 0.5 * cfg.width_m)

    def torn_length(self, ctx) -> float:
        broken = ~ctx.bond_intact
        return float(max(0.0, self.x_beyond[broken].max())) if broken.any() else 0.0

    def deviation(self, ctx) -> float:
        broken = ~ctx.bond_intact
        return float(self.dy[broken].max()) if broken.any() else 0.0


def count_force_drops(force_N: np.ndarray, rel_drop: float = 0.02) -> int:
    """Saw-tooth teeth: falls of more than ``rel_drop`` x peak from a running local maximum."""
    if force_N.size < 2:
        return 0
    thr = rel_drop * float(force_N.max())
    drops, top = 0, force_N[0]
    for f in force_N[1:]:
        if f > top:
            top = f
        elif top - f > thr:
            drops += 1
            top = f
    return drops


def summarize(setup: TearSetup, result, resolved: dict, reference, out: Path) -> dict:
    cfg = setup.config
    d, f, e = result.column("displacement_m"), result.column("force_N"), result.column("elongation")
    torn = result.column("torn_length_m")
    peak = float(f.max()) if f.size else 0.0
    remaining = cfg.length_m - cfg.slit_length_m
    # Tearing phase as the standard's mean: the tear front between 20% and 80% of the unslit length.
    phase = (torn >= 0.2 * remaining) & (torn <= 0.8 * remaining)
    complete = torn >= remaining - 1.5 * cfg.spacing_m
    tear_elong = float(e[np.argmax(complete)]) if complete.any() else None  # None: the tear never reached the end
    summary = {
        **common_summary(result, setup.model, peak, resolved, out),
        "peak_tear_force_N": peak,
        "mean_tear_force_N": float(f[phase].mean()) if phase.any() else None,
        "tearing_phase_displacement_m": [float(d[phase].min()), float(d[phase].max())] if phase.any() else None,
        "tear_completed": bool(complete.any()),
        "tear_elongation": tear_elong,
        # The paper does not define its tear elongation; against the specimen length it reads:
        "tear_elongation_vs_specimen_length": None if tear_elong is None else tear_elong * cfg.slit_length_m / cfg.length_m,
        "elongation_at_separation": result.separation_elongation,
        "force_drops": count_force_drops(f[torn > 0]) if (torn > 0).any() else 0,
        "final_torn_length_m": float(torn[-1]) if torn.size else 0.0,
        "unslit_length_m": remaining,
        "max_tear_deviation_m": float(result.column("tear_deviation_m").max()) if f.size else 0.0,
        "torn_length_vs_displacement": {"displacement_m": d[:: max(1, d.size // 50)].tolist(), "torn_length_m": torn[:: max(1, d.size // 50)].tolist()},
        "first_break": result.first_break,
    }
    if reference is not None:
        summary["reference"] = compare_reference(reference, d, f, cfg.slit_length_m, tear_elong)
    return summary


def write_pictures(setup: TearSetup, result, summary: dict, out: Path, reference=None) -> None:
    d, f = result.column("displacement_m"), result.column("force_N")
    if not f.size:
        return
    ann = [(f"peak {summary['peak_tear_force_N']:.3g} N", float(d[np.argmax(f)]), summary["peak_tear_force_N"])]
    ref = None if reference is None else (reference.displacement_m, reference.force_N)
    law = summary["bond_law"]
    title = f"virtual trouser tear: {law['name']} bonds, {'with' if law['compression'] else 'no'} compression"
    mean = summary.get("mean_tear_force_N")
    window = summary.get("tearing_phase_displacement_m")
    plot_curve(out / "curve.png", d, f, title, ann, ref, ylabel="tear force [N]",
               hlines=[] if mean is None else [(f"mean tear force {mean:.3g} N", mean)],
               spans=[] if window is None else [("window of the mean (tear front 20-80 %)", window[0], window[1])])  # fmt: skip
    if result.frames:
        last = result.frames[-1].elongation
        targets = [0.0, 0.33 * last, 0.66 * last, last]
        labels = [f"separation {100 * t:.0f}%" for t in targets]
        frames = pick_frames(result.frames, targets, labels)
        cfg = setup.config
        slit = ((0.0, 0.5 * cfg.width_m), (cfg.slit_length_m, 0.5 * cfg.width_m))
        plot_broken_bonds(out / "tear_path.png", setup.film, frames, title + ": broken bonds (red) on the flat specimen", slit=slit)
        plot_morphology(out / "morphology.png", setup.film, frames, title + " (side view, x-z)", view=(0, 2),
                        bond_load_per_strain=setup.model.bond_load_per_strain_np)  # fmt: skip


def format_summary(summary: dict) -> str:
    def f(v, scale=1.0, unit=""):
        return "-" if v is None else f"{v * scale:.4g}{unit}"

    return "\n".join(
        [
            f"status: {summary['status']} ({summary['message']})",
            f"peak tear force {f(summary['peak_tear_force_N'], unit=' N')}, mean over the tearing phase {f(summary['mean_tear_force_N'], unit=' N')}",
            f"tear elongation {f(summary['tear_elongation'], 100, '%')} of the slit length, "
            f"{f(summary['tear_elongation_vs_specimen_length'], 100, '%')} of the specimen length (paper: virtual 230.8%, real 217.7%)",
            f"saw-tooth force drops: {summary['force_drops']}; torn {f(summary['final_torn_length_m'], 1e3, ' mm')} of {f(summary['unslit_length_m'], 1e3, ' mm')}",
            f"max deviation of the tear path from the slit line: {f(summary['max_tear_deviation_m'], 1e3, ' mm')}",
            f"{summary['steps']} steps in {summary['wall_time_s']:.1f} s = {f(summary['steps_per_second'])} steps/s on {summary['device']}",
        ]
    )


PROTOCOL = register(
    Protocol(
        name="tear",
        title="trouser tear (GB/T 16578-2008 / ISO 6383-1, paper section 6.2)",
        help="the paper's virtual trouser tear test (GB/T 16578)",
        config_cls=TearConfig,
        build=build,
        summarize=summarize,
        write_pictures=write_pictures,
        format_summary=format_summary,
        headline=("mean_tear_force_N", "peak_tear_force_N", "tear_elongation"),
    )
)
run = PROTOCOL.run
