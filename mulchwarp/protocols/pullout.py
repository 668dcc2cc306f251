"""Pull-out: a film strip buried in a bin of soil, its free end pulled out horizontally at constant speed.

The bin (x along the strip): a floor, a back wall and two side walls (planes) and a front
wall at x = L made of two steel boxes with a slot between them at the strip's height (as
geosynthetic pull-out boxes, ASTM D6706), narrower than the smallest particle, through
which the strip leaves the bin. The strip (``--strip-width-mm`` 20 wide) lies over
``--buried-mm`` (40) inside, on ``--base-mm`` (10) of soil, under ``--depth-mm`` (10) of
soil; ``--free-mm`` (8) of it is outside, its last row of nodes clamped.

Preparation (cached, see :func:`prepared_state`): the base is poured and settled without
the strip; the strip is laid on it, the cover rained on top, and the whole settles with
the clamp held. The settled state is kept in the cache folder (``MULCHWARP_CACHE_DIR``,
default ``~/.cache/mulchwarp``) under a hash of the inputs, so replot and reruns do not
pour again. Then the clamp moves at ``--pull-speed-mm-s`` (50) until
``--max-displacement-mm`` (20), or until the strip is out of the bin or torn off.

Numerics: gravity 9.81 on the soil only (the strip's own weight, 0.09 Pa for 10 um PE, is
left out), the strip's mass scaled x100 (``--mass-scale``; its inertia at 50 mm/s is still
negligible: the wave speed stays 170 x the pull speed), so the step is the soil's (0.2 x
its Rayleigh time) rather than that of a 10-ng node on a soil grain.

Reported: pull force vs displacement (curve.csv ``force_N``; ``force_anchor_N`` is the
force of the soil and the walls on the strip against the pull, ``soil_film_force_x_N``
the soil's alone), the peak force and the displacement at it,
whether the strip slid out or tore, and the theory for a strip that slides as a whole:
``F = 2 mu sigma_v A`` (friction on both faces, mu the film-soil friction, sigma_v =
rho_bulk g h the overburden at the strip, A the buried area), with the bulk density
measured in the settled cover.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..bodies import box
from ..config import FilmRunConfig
from ..soilconfig import SoilFields
from ..errors import InputError, require_finite_positive
from ..fields import MM, param
from ..film import rectangle_film
from ..outputs import contact_warning, pick_frames, plot_curve, plot_morphology
from ..protocol import ProtocolSetup, ProtocolSpec, common_summary, compare_reference, intact_components
from . import Protocol, register

GRAVITY_M_S2 = 9.81
SIDE_GAP_M = 8e-3  # soil beside the strip, each side
BACK_GAP_M = 6e-3  # soil behind the strip's buried end
SMOOTH_WINDOW_M = 1e-3  # the summary's smoothed peak: the pull's mean over this much displacement


@dataclasses.dataclass(frozen=True)
class PulloutConfig(SoilFields, FilmRunConfig):
    """Pull-out test inputs (SI)."""

    unused: ClassVar[dict] = {name: "the pull-out is driven at its set speed, not paced: the soil's resistance depends on the speed"
                              for name in ("pace_max", "approach_pace")}

    strip_width_m: float = param(0.02, "--strip-width-mm", MM, "strip width [mm] (default 20)", kind="positive", group="protocol")
    buried_length_m: float = param(0.04, "--buried-mm", MM, "strip length inside the bin [mm] (default 40)", kind="positive", group="protocol")
    free_length_m: float = param(0.008, "--free-mm", MM, "strip length outside the bin, to the clamp [mm] (default 8)", kind="positive",
                                 group="protocol")  # fmt: skip
    depth_m: float = param(0.01, "--depth-mm", MM, "soil cover over the strip [mm] (default 10)", kind="positive", group="protocol")
    base_depth_m: float = param(0.01, "--base-mm", MM, "soil under the strip [mm] (default 10)", kind="positive", group="protocol")
    pull_speed_m_s: float = param(0.05, "--pull-speed-mm-s", MM, "pull speed [mm/s] (default 50)", kind="positive", group="protocol")
    max_displacement_m: float = param(0.02, "--max-displacement-mm", MM, "stop at this pull [mm] (default 20)", kind="positive", group="protocol")
    speedup: float = param(1.0, "--speedup", 1.0, "speed-up over --pull-speed-mm-s (default 1)", kind="positive", group="numerics")
    mass_scale: float = param(100.0, "--mass-scale", 1.0, "strip node mass scaling (default 100; see docs/soil.md)", kind="positive",
                              group="numerics")  # fmt: skip
    gravity_m_s2: float = param(GRAVITY_M_S2, "--gravity", 1.0, "gravity on the soil along -z [m/s^2] (default 9.81)", kind="positive",
                                group="film")  # fmt: skip
    frames: int = param(400, "--frames", None, "output rows in curve.csv (default 400)", kind="int", group="numerics")
    damping: float = param(0.0, "--damping", 1.0, "Cundall damping of the strip's nodes in [0, 1) (default 0: the soil damps it; "
                           "damping would pull against the sliding strip)", kind="nonnegative", group="numerics")  # fmt: skip

    def __post_init__(self):
        super().__post_init__()
        for name in ("strip_width_m", "buried_length_m", "free_length_m", "depth_m", "base_depth_m", "pull_speed_m_s", "max_displacement_m"):
            require_finite_positive(name, getattr(self, name))
        if self.strip_width_m < 2 * self.spacing_m or self.buried_length_m < 2 * self.spacing_m:
            raise InputError(f"the strip must be at least 2 spacings ({2 * self.spacing_m:g} m) wide and long")
        for name in ("depth_m", "base_depth_m"):
            if getattr(self, name) < 2.0 * self.particle_radius_m:
                raise InputError(f"{name} must be at least one particle diameter ({2 * self.particle_radius_m:g} m), got {getattr(self, name):g}")

    # -- the scene ------------------------------------------------------------------------------

    @property
    def bin_m(self) -> tuple:
        """(length, width) of the bin's inside [m]."""
        return self.buried_length_m + BACK_GAP_M, self.strip_width_m + 2 * SIDE_GAP_M

    @property
    def slot_m(self) -> float:
        """Height of the slot in the front wall: below the smallest particle's diameter, well above the film."""
        return self.particle_radius_m * (1.0 - self.radius_spread)

    def prep_key(self) -> str:
        """A hash of every input the prepared (settled) state depends on, and of the code that makes it."""
        from ..soilbed import scene_key

        skip = {"pull_speed_m_s", "max_displacement_m", "frames", "usd_every", "usd_soil_every", "usd_display_width_m", "pace_max", "approach_pace", "threads", "speedup", "dt_s",
                "film_substeps"}  # fmt: skip
        return scene_key(self, skip)


def _base_bed(cfg: PulloutConfig, log=print):
    from ..soilbed import BedSpec, pour_bed_saying

    material, pair, _ = cfg.soil_parts()
    length, width = cfg.bin_m
    spec = BedSpec(length, width, cfg.base_depth_m, cfg.particle_radius_m, cfg.radius_spread, material, pair, cfg.body_pair(), seed=cfg.seed,
                   settle_time_s=0.6)  # fmt: skip
    return pour_bed_saying(spec, "pullout: pouring the base bed", log, device=cfg.device, threads=cfg.threads)


def _scene(cfg: PulloutConfig, base_positions, base_radii):
    """(film, ModelBuilder, strip height [m], pull-clamp nodes) of the burial on a base bed."""
    from ..soil import Soil
    from ..soilbed import BedSpec, box_walls, cover_cloud, lay_film

    length, width = cfg.bin_m
    x0 = length - cfg.buried_length_m
    y0 = SIDE_GAP_M
    strip = rectangle_film(cfg.strip_width_m, cfg.buried_length_m + cfg.free_length_m, cfg.spacing_m, cfg.topology)
    film = lay_film(strip, base_positions, base_radii, origin_xy_m=(x0, y0), margin_m=cfg.r_max_m)
    z_film = float(film.node_pos_m[0, 2])
    material, pair, film_pair = cfg.soil_parts()
    # the cover: rained from above the strip
    cover_spec = BedSpec(length, width, cfg.depth_m, cfg.particle_radius_m, cfg.radius_spread, material, pair, cfg.body_pair())
    cover, cover_r = cover_cloud(cover_spec, (0.0, 0.0), (length, width), cfg.depth_m, z_film + 0.3e-3, seed=cfg.seed + 1)
    pos = np.concatenate([base_positions, cover])
    radii = np.concatenate([base_radii, cover_r])
    soil = Soil(pos, radii, material, soil_soil=pair, soil_body=cfg.body_pair(), soil_film=film_pair)
    builder = cfg.model_builder(film, cfg.strip_width_m)
    builder.add_soil(soil)
    box_walls(builder, length, width, friction=cfg.soil_friction, sides=("x0", "y0", "y1"))
    # the front wall: two boxes with the slot between them at the strip's height
    thick, y_lo, y_hi = 4e-3, -5e-3, width + 5e-3
    z_top = float(cover[:, 2].max()) + 4 * cfg.r_max_m
    lower = (0.0, z_film - 0.5 * cfg.slot_m)
    upper = (z_film + 0.5 * cfg.slot_m, z_top)
    for name, (za, zb) in (("front_lower", lower), ("front_upper", upper)):  # smooth for the film (a greased slot)
        builder.add_body(name, box((thick, y_hi - y_lo, zb - za), (length + 0.5 * thick, 0.5 * (y_lo + y_hi), 0.5 * (za + zb))),
                         friction=0.0)  # fmt: skip
    x = film.node_pos_m
    end = np.flatnonzero(x[:, 0] > x[:, 0].max() - 0.5 * cfg.spacing_m)
    builder.add_clamp("pull", end, "xyz")
    return film, builder, z_film, end


def prepared_state(cfg: PulloutConfig, model, solver, base_bed, log=print):
    """The settled burial (film on the base, cover rained over it, settled with the clamp held), cached on disk.

    Returns (state, control, info) with the clock at 0.
    """
    from ..scenecache import cache_dir
    from ..soilbed import BedSpec, load_prepared, settle_and_keep

    path = cache_dir() / f"pullout_{cfg.prep_key()}.npz"
    kept = load_prepared(path, model)
    if kept is not None:
        return kept
    material, pair, _ = cfg.soil_parts()
    length, width = cfg.bin_m
    spec = BedSpec(length, width, cfg.depth_m, cfg.particle_radius_m, cfg.radius_spread, material, pair, cfg.body_pair(), settle_time_s=0.6)
    state, control, info = settle_and_keep(path, model, solver, spec, "pullout: burying the strip", log)
    info["base_bed"] = {k: v for k, v in base_bed.stats.items() if k != "core_box_m"}
    return state, control, info


class PulloutStop:
    """Stop rule: the strip is out of the bin (its buried end passed the slot), or torn off the clamp."""

    def __init__(self, front_x_m: float, pull_nodes: np.ndarray, tail_nodes: np.ndarray):
        self.front_x_m, self.pull_nodes, self.tail_nodes = front_x_m, pull_nodes, tail_nodes

    def __call__(self, ctx) -> str | None:
        comp = intact_components(ctx.spec.model, ctx.bond_intact)
        if not np.isin(comp[self.tail_nodes], comp[self.pull_nodes]).any():
            return "torn: the buried end is no longer joined to the clamp"
        if ctx.node_pos_m[self.tail_nodes, 0].min() > self.front_x_m:
            return "slid out: the whole strip is out of the bin"
        return None


PulloutSetup = ProtocolSetup


def build(config: PulloutConfig | None = None, log=print, base_bed=None, prepare: bool = True) -> PulloutSetup:
    """Pour the base (or take ``base_bed``, a run folder's own :data:`mulchwarp.runfolder.SOIL_BASE_NAME`), bury the strip
    (both cached), and make the model, solver and spec of the pull. ``prepare=False``: the model as built, without
    the burial's state (what a run folder's pictures need)."""
    cfg = config or PulloutConfig()
    from ..solver import Solver
    from ..forces import BondForces

    from ..scenecache import cache_dir
    from ..soilbed import load_bed

    bed_path = cache_dir() / f"pullout_base_{cfg.prep_key()}.npz"
    if base_bed is not None:
        base = load_bed(base_bed)
    elif bed_path.exists():
        base = load_bed(bed_path)
    else:
        log(f"pullout: pouring the base bed ({cfg.bin_m[0] * 1e3:.0f} x {cfg.bin_m[1] * 1e3:.0f} x {cfg.base_depth_m * 1e3:.0f} mm)")
        base = _base_bed(cfg, log)
        bed_path.parent.mkdir(parents=True, exist_ok=True)
        base.save(bed_path)
    film, builder, z_film, pull_nodes = _scene(cfg, base.positions_m, base.radii_m)
    model = builder.finalize(cfg.device)
    # gravity on the soil only (the strip's weight is 1e-4 of the overburden; its mass is scaled for the step)
    solver = Solver(model, damping=cfg.damping, gravity_m_s2=(0.0, 0.0, -cfg.gravity_m_s2), force_terms=[BondForces()],
                    self_contact=cfg.self_contact, threads=cfg.threads, film_substeps=cfg.film_substeps)  # fmt: skip
    dt = cfg.dt_s if cfg.dt_s is not None else cfg.dt_safety * solver.stable_dt_s
    model.check_time_step(dt)
    state, control, info = prepared_state(cfg, model, solver, base, log=log) if prepare else (model.state(), model.control(), {})
    length, _ = cfg.bin_m
    x = film.node_pos_m
    tail = np.flatnonzero(x[:, 0] < x[:, 0].min() + 0.5 * cfg.spacing_m)
    speed = cfg.pull_speed_m_s * cfg.speedup
    spec = ProtocolSpec(
        name="pullout",
        model=model,
        solver=solver,
        control=control,
        pull_clamp="pull",
        anchor_clamp=None,
        clamp_velocity_m_s={"pull": (speed, 0.0, 0.0)},
        gauge_length_m=cfg.buried_length_m,  # "elongation" = pull / buried length
        dt_s=dt,
        max_elongation=cfg.max_displacement_m / cfg.buried_length_m,
        end_message=f"pulled {cfg.max_displacement_m * 1e3:g} mm, the largest pull; the strip neither slid out nor tore",
        frame_count=cfg.frames,
        usd_every=cfg.usd_every,
        tail_elongation=0.0,
        tail_wave_transits=0.0,
        dense_until_elongation=0.0,
        columns={"strip_tail_x_m": lambda ctx: float(ctx.node_pos_m[tail, 0].mean())},
        stop_rule=PulloutStop(length, pull_nodes, tail),
        stop_every_row=True,
        stop_without_breaks=True,
        initial_state=state,
        usd_soil_every=cfg.usd_soil_every,
    )
    setup = ProtocolSetup(cfg, film, model, solver, control, spec)
    setup.base_bed = base  # the run folder keeps it: its pictures are drawn again without pouring (protocols.replot)
    setup.burial = dict(info, strip_height_m=z_film, front_x_m=length)
    return setup


def overburden_force_N(cfg: PulloutConfig, bulk_density_kg_m3: float, cover_m: float) -> float:
    """2 sigma_v A: the overburden rho g h on both faces of the buried area [N]."""
    return 2.0 * bulk_density_kg_m3 * cfg.gravity_m_s2 * cover_m * cfg.strip_width_m * cfg.buried_length_m


def window_mean(d: np.ndarray, f: np.ndarray, window_m: float) -> np.ndarray:
    """The mean of ``f`` over the rows within +- window_m / 2 of each row's displacement (``d`` non-decreasing; a row
    at the window's edge, as regular rows are, counts: the edge is widened by 1e-6 of it)."""
    if not f.size:
        return f
    cs = np.concatenate([[0.0], np.cumsum(f)])
    half = 0.5 * window_m * (1.0 + 1e-6)
    lo = np.searchsorted(d, d - half, side="left")
    hi = np.searchsorted(d, d + half, side="right")
    return (cs[hi] - cs[lo]) / (hi - lo)


def summarize(setup: PulloutSetup, result, resolved: dict, reference, out: Path) -> dict:
    cfg, model = setup.config, setup.model
    d, f = result.column("displacement_m"), result.column("force_N")
    ipk = int(np.argmax(f)) if f.size else 0
    peak = float(f[ipk]) if f.size else 0.0
    burial = getattr(setup, "burial", {})
    rho = float(burial.get("bulk_density_kg_m3", math.nan))
    cover = float(burial.get("surface_height_m", math.nan)) - float(burial.get("strip_height_m", math.nan))
    normal = overburden_force_N(cfg, rho, cover) if np.isfinite(rho) and np.isfinite(cover) else None
    theory = cfg.film_friction * normal if normal is not None else None  # 2 mu sigma_v A: Coulomb friction on both faces
    smooth = window_mean(d, f, SMOOTH_WINDOW_M)
    ism = int(np.argmax(smooth)) if f.size else 0
    tail = result.column("strip_tail_x_m")
    outcome = "torn" if result.message.startswith("torn") else "slid out" if result.message.startswith("slid") else "still in"
    summary = {
        # the strip slides as a whole: its kinetic / elastic energy is no quasi-static indicator here (reported, not warned)
        **common_summary(result, model, peak, resolved, out, warn=False),
        "peak_force_N": peak,
        "displacement_at_peak_m": float(d[ipk]) if d.size else 0.0,
        "outcome": outcome,
        "strip_tail_travel_m": float(tail[-1] - tail[0]) if tail.size else 0.0,
        "theory_force_N": theory,
        "peak_over_theory": peak / theory if theory else None,
        # the pull sticks and slips grain by grain (+-10 mN on ~65 mN in the default run; its raw peak fell at 2.25,
        # 4.2 and 6.95 mm in three burials): its mean over 1 mm of pull is the steadier number to compare
        "smoothing_window_m": SMOOTH_WINDOW_M,
        "peak_force_smoothed_N": float(smooth[ism]) if f.size else 0.0,
        "displacement_at_smoothed_peak_m": float(d[ism]) if d.size else 0.0,
        "smoothed_peak_over_theory": float(smooth[ism]) / theory if theory and f.size else None,
        # what a pull-out box reports: the interface friction the pull mobilises, peak / (2 sigma_v A) (the contact's mu is
        # film_friction; grains that roll on the film mobilise less)
        "apparent_friction": peak / normal if normal else None,
        "smoothed_apparent_friction": float(smooth[ism]) / normal if normal and f.size else None,
        "theory": "2 mu sigma_v A: friction on both faces, sigma_v = rho_bulk g h (rho_bulk measured in the settled cover, h the soil over the strip)",
        "cover_m": cover,
        "bulk_density_kg_m3": rho,
        "buried_area_m2": cfg.strip_width_m * cfg.buried_length_m,
        "soil_particles": int(model.soil.count),
        "max_soil_film_overlap_ratio": float(result.column("soil_film_overlap_ratio").max()) if f.size else 0.0,
        "max_soil_body_overlap_ratio": float(result.column("soil_body_overlap_ratio").max()) if f.size else 0.0,
        "max_penetration_m": float(result.column("max_penetration_m").max()) if f.size else 0.0,
        "burial": {k: v for k, v in burial.items() if k != "core_box_m"},
    }
    if reference is not None:
        summary["reference"] = compare_reference(reference, d, f, cfg.buried_length_m, result.separation_elongation)
    return summary


def write_pictures(setup: PulloutSetup, result, summary: dict, out: Path, reference=None) -> None:
    d, f = result.column("displacement_m"), result.column("force_N")
    if not f.size:
        return
    cfg = setup.config
    title = f"pull-out: {cfg.strip_width_m * 1e3:g} x {cfg.buried_length_m * 1e3:g} mm strip under {summary['cover_m'] * 1e3:.1f} mm of soil"
    ann = [(f"peak {summary['peak_force_N']:.3g} N", summary["displacement_at_peak_m"], summary["peak_force_N"])]
    extra = {"soil and slot on the strip (against the pull)": (d, result.column("force_anchor_N")),
             f"mulchwarp, mean over {SMOOTH_WINDOW_M * 1e3:g} mm of pull": (d, window_mean(d, f, SMOOTH_WINDOW_M))}
    if summary.get("theory_force_N"):
        tail = result.column("strip_tail_x_m")
        left = np.clip(1.0 - (tail - tail[0]) / cfg.buried_length_m, 0.0, 1.0)  # the buried area left as the strip comes out
        extra["2 mu sigma_v A (area still buried)"] = (d, summary["theory_force_N"] * left)
    ref = None if reference is None else (reference.displacement_m, reference.force_N)
    plot_curve(out / "curve.png", d, f, title, ann, ref, ylabel="pull force [N]", extra=extra, warning=contact_warning(summary))
    if result.frames:
        last = result.frames[-1].elongation
        targets = [0.0, 0.5 * last, last]
        labels = ["start", f"{0.5 * last * cfg.buried_length_m * 1e3:.1f} mm", f"{last * cfg.buried_length_m * 1e3:.1f} mm (end)"]
        frames = pick_frames(result.frames, targets, labels)
        load = setup.model.bond_load_per_strain_np
        plot_morphology(out / "top.png", setup.film, frames, title + " (strip, top, x-y)", view=(0, 1), bond_load_per_strain=load)


def format_summary(summary: dict) -> str:
    def f(v, scale=1.0, unit=""):
        return "-" if v is None else f"{v * scale:.4g}{unit}"

    return "\n".join([
        f"status: {summary['status']} ({summary['message']}); the strip {summary['outcome']}",
        f"peak pull force {f(summary['peak_force_N'], unit=' N')} at {f(summary['displacement_at_peak_m'], 1e3, ' mm')}; "
        f"2 mu sigma_v A = {f(summary['theory_force_N'], unit=' N')} (peak / theory {f(summary['peak_over_theory'])})",
        f"mean over {f(summary.get('smoothing_window_m'), 1e3, ' mm')} of pull: peak {f(summary.get('peak_force_smoothed_N'), unit=' N')} at "
        f"{f(summary.get('displacement_at_smoothed_peak_m'), 1e3, ' mm')} (/ theory {f(summary.get('smoothed_peak_over_theory'))})",
        f"apparent interface friction, peak / (2 sigma_v A): {f(summary.get('apparent_friction'))} (mean over "
        f"{f(summary.get('smoothing_window_m'), 1e3, ' mm')}: {f(summary.get('smoothed_apparent_friction'))}; the contact's mu "
        f"{f(summary.get('inputs', {}).get('config', {}).get('film_friction'))})",
        f"cover {f(summary['cover_m'], 1e3, ' mm')}, bulk density {f(summary['bulk_density_kg_m3'], unit=' kg/m^3')}, "
        f"{summary['soil_particles']} particles",
        f"largest soil overlap / radius: film {f(summary['max_soil_film_overlap_ratio'])}, walls {f(summary['max_soil_body_overlap_ratio'])}",
        f"{summary['steps']} steps in {summary['wall_time_s']:.1f} s = {f(summary['steps_per_second'])} steps/s on {summary['device']}",
    ])  # fmt: skip


PROTOCOL = register(
    Protocol(
        name="pullout",
        title="pull-out of a film strip buried in soil (geosynthetic pull-out box, ASTM D6706-style)",
        help="a film strip buried in a soil bin, pulled out horizontally",
        config_cls=PulloutConfig,
        build=build,
        summarize=summarize,
        write_pictures=write_pictures,
        format_summary=format_summary,
        headline=("peak_force_N", "peak_over_theory", "apparent_friction"),
        animation_view="side",
    )
)
run = PROTOCOL.run
