"""Angle of repose by the lifting-cylinder test, the usual calibration of a DEM soil.

A steel tube (``--cylinder-mm`` 30 inner diameter, 2 mm wall) stands on the floor (a plane
with the soil-wall friction and rolling resistance); particles are rained into it to
``--fill-mm`` (40) and settle. Then the tube is lifted at ``--lift-speed-mm-s`` (20): the
soil flows out and forms a heap. When the tube has cleared the heap, the run goes on until
the heap is at rest (the mean kinetic energy per particle below 1e-4 m g r) or for
``--settle-ms`` (300) after the tube cleared it, whichever comes first.

The angle: the heap's surface is the highest particle top in rings of one particle
diameter around the tube's axis; a straight line fitted to that profile between 20 % and
80 % of the heap's radius (where the top of the flank is, away from the crest and the toe)
gives the angle ``atan(-slope)``. The floor is rough by default: a hexagonal layer of fixed
grains out to 3.5 tube radii (``--no-rough-base``: the flat plate, on which spheres roll
far). Reported with the heap's height and radius, the fit's
residual, and the profile (``profile.png``, ``side.png`` at a few stages). ``--reference`` takes a measured heap's
profile (:func:`mulchwarp.reference.read_heap_profile`), read and fitted by the run's rule and compared (:func:`compare_heap`).

curve.csv: time, the tube's travel (``displacement_m``), the soil's vertical drag on the
tube (``force_N``), the heap height and the soil's kinetic energy.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..bodies import Motion
from ..config import FilmRunConfig
from ..errors import InputError, require_finite_positive
from ..fields import MM, param
from ..protocol import ProtocolSetup, ProtocolSpec, common_summary
from ..reference import read_heap_profile
from ..soilconfig import SoilFields
from . import Protocol, register

WALL_M = 2e-3  # the tube's wall thickness
FIT_RANGE = (0.2, 0.8)  # of the heap's radius: the flank fitted for the angle


@dataclasses.dataclass(frozen=True)
class ReposeConfig(SoilFields, FilmRunConfig):
    """Lifting-cylinder angle-of-repose inputs (SI). There is no film: its inputs are refused (``film_free``)."""

    film_free: ClassVar[str] = "the angle-of-repose test has no film"

    cylinder_diameter_m: float = param(0.03, "--cylinder-mm", MM, "inner diameter of the tube [mm] (default 30)", kind="positive",
                                       group="protocol")  # fmt: skip
    fill_height_m: float = param(0.04, "--fill-mm", MM, "height of the soil in the tube before lifting [mm] (default 40)", kind="positive",
                                 group="protocol")  # fmt: skip
    lift_speed_m_s: float = param(0.02, "--lift-speed-mm-s", MM, "lifting speed [mm/s] (default 20)", kind="positive", group="protocol")
    rough_base: bool = param(True, "--rough-base", None, "a floor of fixed particles (a rough base, as sand glued to the plate; "
                             "--no-rough-base: a flat plate with the soil-wall contact)", kind="bool", group="protocol")  # fmt: skip
    settle_time_s: float = param(0.3, "--settle-ms", MM, "most time for the heap to come to rest after the tube cleared it [ms] (default 300)",
                                 kind="positive", group="protocol")  # fmt: skip
    speedup: float = param(1.0, "--speedup", 1.0, "speed-up of the lift (default 1)", kind="positive", group="numerics")
    gravity_m_s2: float = param(9.81, "--gravity", 1.0, "gravity along -z [m/s^2] (default 9.81)", kind="positive", group="protocol")
    frames: int = param(200, "--frames", None, "output rows in curve.csv (default 200)", kind="int", group="numerics")

    def __post_init__(self):
        super().__post_init__()
        for name in ("cylinder_diameter_m", "fill_height_m", "lift_speed_m_s", "settle_time_s"):
            require_finite_positive(name, getattr(self, name))
        if self.cylinder_diameter_m < 6 * self.r_max_m:
            raise InputError(f"cylinder_diameter_m must be at least 3 particle diameters ({6 * self.r_max_m:g} m), got {self.cylinder_diameter_m:g}")
        if self.fill_height_m < 4 * self.r_max_m:
            raise InputError(f"fill_height_m must be at least 2 particle diameters ({4 * self.r_max_m:g} m), got {self.fill_height_m:g}")


def _tube(inner_radius_m: float, height_m: float, z0_m: float):
    import trimesh

    from ..bodies import mesh_shape

    m = trimesh.creation.annulus(r_min=inner_radius_m, r_max=inner_radius_m + WALL_M, height=height_m, sections=48)
    m.apply_translation((0.0, 0.0, z0_m + 0.5 * height_m))
    shape = mesh_shape(m)
    return dataclasses.replace(shape, description=f"tube {2e3 * inner_radius_m:g} mm inner diameter, {1e3 * height_m:g} mm high")


def _fill(cfg: ReposeConfig):
    """Settled particles in the standing tube (pour, then settle), cached by input hash."""
    from ..soilbed import BedSpec, starting_cloud

    a = 0.5 * cfg.cylinder_diameter_m
    side = 2 * a
    material, pair, _ = cfg.soil_parts()
    # a square cloud as tall as needed, trimmed to the tube's inside
    spec = BedSpec(side, side, cfg.fill_height_m, cfg.particle_radius_m, cfg.radius_spread, material, pair, cfg.body_pair(), seed=cfg.seed)
    count = int(round(spec.particle_count() * math.pi / 4.0))
    pos, radii = starting_cloud(spec, count=int(count * 1.6), rng=np.random.default_rng(cfg.seed))
    keep = np.hypot(pos[:, 0] - a, pos[:, 1] - a) < a - 1.1 * cfg.r_max_m
    pos, radii = pos[keep][:count], radii[keep][:count]
    pos[:, :2] -= a  # the tube's axis at x = y = 0
    return pos, radii


def build(config: ReposeConfig | None = None, log=print, prepare: bool = True) -> ProtocolSetup:
    """The lifting-cylinder test's model, solver and spec, the tube filled and settled (cached). ``prepare=False``: the
    model as built, the fill unsettled (what a run folder's pictures need)."""
    cfg = config or ReposeConfig()
    from ..model import ModelBuilder
    from ..soil import Soil
    from ..solver import Solver

    material, pair, _ = cfg.soil_parts()
    pos, radii = _fill(cfg)
    a = 0.5 * cfg.cylinder_diameter_m
    height = float(pos[:, 2].max()) + 3 * cfg.r_max_m
    fixed = np.zeros(len(pos), dtype=bool)
    if cfg.rough_base:  # a hexagonal layer of fixed grains on the floor, out to 3.5 tube radii; the fill sits on it
        r = cfg.particle_radius_m
        step = 2.0 * r
        n = int(3.5 * a / step) + 1
        ii, jj = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
        bx = (ii + 0.5 * (jj % 2)) * step
        by = jj * step * math.sqrt(3.0) / 2.0
        disc = np.hypot(bx, by) <= 3.5 * a
        base = np.stack([bx[disc], by[disc], np.full(int(disc.sum()), r)], axis=1)
        pos = np.concatenate([base, pos + [0.0, 0.0, 2.0 * r]])
        radii = np.concatenate([np.full(len(base), r), radii])
        fixed = np.concatenate([np.ones(len(base), dtype=bool), fixed])
        height += 2.0 * r
    builder = ModelBuilder(None)
    builder.add_soil(Soil(pos, radii, material, soil_soil=pair, soil_body=cfg.body_pair(), fixed=fixed))
    builder.add_ground(0.0, friction=cfg.soil_friction, name="floor")
    bottom = (2.0 * cfg.particle_radius_m if cfg.rough_base else 0.0) + 0.5e-3  # just above the floor (the rough base's grains)
    builder.add_body("tube", _tube(a, height, bottom), Motion(pivot_m=(0.0, 0.0, 0.0)))
    model = builder.finalize(cfg.device)
    solver = Solver(model, gravity_m_s2=(0.0, 0.0, -cfg.gravity_m_s2), threads=cfg.threads)
    dt = cfg.dt_s if cfg.dt_s is not None else cfg.dt_safety * solver.stable_dt_s
    model.check_time_step(dt)
    state, control = _settled_fill(cfg, model, solver, dt, log) if prepare else (model.state(), model.control())
    speed = cfg.lift_speed_m_s * cfg.speedup
    rows_per_s = cfg.frames / (height / speed + cfg.settle_time_s)
    # the tube clears the heap by the time its bottom is 0.5 mm above the heap's top (HeapAtRest), and the run stops
    # settle_time_s later at the latest, at the next row. A cohesionless heap stands no higher than a cone of the fill's
    # bulk volume at EXPECTED_STEEPEST_DEG (the fill's column drains before the tube clears it); a cohesive one no
    # higher than the fill
    fill_top_m = float(np.max(state.soil_pos.numpy()[~fixed, 2]))
    clear_lift_m = max(0.0, min(fill_top_m, heap_top_bound_m(cfg, fill_top_m)) + 0.5e-3 - bottom)
    max_elongation = 1.0 + cfg.settle_time_s * speed / height
    expected_elongation = (clear_lift_m + cfg.settle_time_s * speed) / height + max_elongation / max(1, cfg.frames)
    spec = ProtocolSpec(
        name="repose",
        model=model,
        solver=solver,
        control=control,
        pull_clamp=None,
        anchor_clamp=None,
        clamp_velocity_m_s={},
        gauge_length_m=height,  # "elongation" = lift / tube height
        dt_s=dt,
        max_elongation=max_elongation,
        expected_elongation=expected_elongation,
        end_message=f"the tube rose its whole height, {height * 1e3:g} mm, and {cfg.settle_time_s * 1e3:g} ms of lift more, "
        "without clearing the heap",
        frame_count=cfg.frames,
        usd_every=cfg.usd_every,
        tail_elongation=0.0,
        tail_wave_transits=0.0,
        dense_until_elongation=0.0,
        columns={"heap_height_m": lambda ctx: float(np.max(ctx.state.soil_pos.numpy()[~fixed, 2] + radii[~fixed])),
                 "tube_bottom_z_m": lambda ctx: float(ctx.state.body_pivot.numpy()[1, 2])},  # fmt: skip
        stop_rule=HeapAtRest(bottom, model, cfg.gravity_m_s2, cfg.settle_time_s),
        stop_every_row=True,
        stop_without_breaks=True,
        load_body="tube",
        body_velocity_m_s={"tube": (0.0, 0.0, speed)},
        initial_state=state,
        usd_soil_every=cfg.usd_soil_every,
    )
    setup = ProtocolSetup(cfg, None, model, solver, control, spec)
    setup.rows_per_s = rows_per_s
    return setup


def _settled_fill(cfg, model, solver, dt, log=print):
    """The fill settled in the standing tube (clock reset to 0), cached under a hash of the inputs."""
    from ..scenecache import cache_dir
    from ..soilbed import BedSpec, load_prepared, scene_key, settle_and_keep

    skip = {"lift_speed_m_s", "frames", "usd_every", "usd_soil_every", "usd_display_width_m", "speedup", "settle_time_s"}
    path = cache_dir() / f"repose_{scene_key(cfg, skip)}.npz"
    kept = load_prepared(path, model)
    if kept is not None:
        return kept[:2]
    material, pair, _ = cfg.soil_parts()
    spec = BedSpec(cfg.cylinder_diameter_m, cfg.cylinder_diameter_m, cfg.fill_height_m, cfg.particle_radius_m, cfg.radius_spread,
                   material, pair, cfg.body_pair(), settle_time_s=0.6)  # fmt: skip
    state, control, _ = settle_and_keep(path, model, solver, spec, "repose: filling the tube", log, measure=False)
    return state, control


#: The steepest angle a cohesionless heap of this test is expected to stand at, for the run's expected end: the
#: calibration sweeps' steepest is 32 deg (mu 0.5, mu_r 0.3; docs/soil.md). A steeper heap runs past the expected
#: end, which the progress says, and counts on to the planned one.
EXPECTED_STEEPEST_DEG = 40.0


def heap_top_bound_m(cfg: ReposeConfig, fill_top_m: float) -> float:
    """The highest top the heap is expected to stand at: the fill's top for a cohesive soil, else the apex of a cone
    of the settled fill's bulk volume (the tube's cross-section times the fill's height above the floor or the rough
    base) at EXPECTED_STEEPEST_DEG, h = (3 a^2 H tan^2 theta)^(1/3), on the same floor."""
    if cfg.soil_cohesion_J_m3 > 0.0:
        return fill_top_m
    floor = 2.0 * cfg.particle_radius_m if cfg.rough_base else 0.0
    a, fill = 0.5 * cfg.cylinder_diameter_m, max(0.0, fill_top_m - floor)
    return floor + (3.0 * a * a * fill * math.tan(math.radians(EXPECTED_STEEPEST_DEG)) ** 2) ** (1.0 / 3.0)


class HeapAtRest:
    """Stop rule: the tube has cleared the heap, and the heap is at rest (mean kinetic energy per particle below
    1e-4 m g r) or ``settle_time_s`` has passed since the tube cleared it (a few grains may roll on for long)."""

    def __init__(self, tube_bottom_m: float, model, gravity: float, settle_time_s: float):
        self.tube_bottom_m = tube_bottom_m
        soil = model.soil
        self.free = ~soil.soil.fixed
        self.scale = float(np.mean(soil.mass_np) * gravity * np.mean(soil.radius_np)) * int(self.free.sum())
        self.settle_time_s = settle_time_s
        self.cleared_at_s = None

    def resume_state(self) -> dict:  # a resumed run (mulchwarp.resume) goes on with the time the tube cleared the heap
        return {"cleared_at_s": self.cleared_at_s}

    def restore_state(self, saved: dict) -> None:
        self.cleared_at_s = saved["cleared_at_s"]

    def __call__(self, ctx) -> str | None:
        st = ctx.state
        bottom = self.tube_bottom_m + float(st.body_pivot.numpy()[1, 2])  # the tube's bottom rose with its pivot
        top = float(np.max(st.soil_pos.numpy()[self.free, 2]))
        if bottom <= top + 0.5e-3:
            return None
        t = ctx.measurement.time_s
        if self.cleared_at_s is None:
            self.cleared_at_s = t
        if ctx.measurement.soil["kinetic_energy_J"] < 1e-4 * self.scale:
            return "the heap is at rest"
        if t - self.cleared_at_s >= self.settle_time_s:
            return f"{self.settle_time_s * 1e3:g} ms after the tube cleared the heap"
        return None


def heap_profile(pos: np.ndarray, radii: np.ndarray, bin_m: float) -> tuple:
    """(ring centre radius [m], highest particle top [m]) of rings of width bin_m around the axis x = y = 0."""
    rho = np.hypot(pos[:, 0], pos[:, 1])
    top = pos[:, 2] + radii
    nb = int(rho.max() // bin_m) + 1
    idx = (rho // bin_m).astype(int)
    h = np.full(nb, np.nan)
    for k in range(nb):
        sel = idx == k
        if sel.any():
            h[k] = top[sel].max()
    return (np.arange(nb) + 0.5) * bin_m, h


#: The heap is where its surface stands higher than this many mean grain diameters: lower, the grains that ran out
#: lie a layer or two deep on the floor around it. A measured profile is read by the same rule (:func:`compare_heap`).
HEAP_MIN_DIAMETERS = 1.5


def repose_angle(pos: np.ndarray, radii: np.ndarray) -> dict:
    """The angle of repose [deg] from a line fitted to the heap's surface profile over FIT_RANGE of its radius."""
    d = 2.0 * float(np.mean(radii))
    rc, h = heap_profile(pos, radii, d)
    low = HEAP_MIN_DIAMETERS * d
    ok = np.isfinite(h) & (h > low)  # the heap, not the single grains spread on the floor around it
    if ok.sum() < 4:  # no heap: the soil flowed out into a layer a grain or two deep (spheres rolling freely do)
        return {"angle_deg": 0.0, "heap_height_m": float(np.nanmax(h)), "heap_radius_m": float(rc[np.isfinite(h)].max()), "fit_rings": 0,
                "fit_rms_m": 0.0, "fit_range_of_radius": list(FIT_RANGE), "heap_min_height_m": low, "profile_r_m": rc.tolist(),
                "profile_top_m": [None if not np.isfinite(v) else float(v) for v in h], "fit_line": [0.0, float(np.nanmax(h))],
                "no_heap": f"fewer than 4 rings are higher than {HEAP_MIN_DIAMETERS:g} particle diameters: the soil spread out flat "
                           "(angle 0)"}  # fmt: skip
    edge, slope, icpt, sel, rms = fit_flank(rc, h, ok)
    return {
        "angle_deg": float(math.degrees(math.atan(-slope))),
        "heap_height_m": float(np.nanmax(h)),
        "heap_radius_m": edge,
        "fit_rings": int(sel.sum()),
        "fit_rms_m": rms,
        "fit_range_of_radius": list(FIT_RANGE),
        "heap_min_height_m": low,
        "profile_r_m": rc.tolist(),
        "profile_top_m": [None if not np.isfinite(v) else float(v) for v in h],
        "fit_line": [float(slope), float(icpt)],
    }


def fit_flank(r: np.ndarray, h: np.ndarray, ok: np.ndarray) -> tuple:
    """The line fitted to a profile's flank: ``ok`` marks the heap's points, the heap's edge is the farthest of them,
    and the fit takes those within FIT_RANGE of that edge (all of them where fewer than 3 are). Returns (edge [m],
    slope, intercept [m], the points fitted, the fit's rms residual [m])."""
    edge = float(r[ok].max())
    sel = ok & (r >= FIT_RANGE[0] * edge) & (r <= FIT_RANGE[1] * edge)
    if sel.sum() < 3:
        sel = ok
    slope, icpt = np.polyfit(r[sel], h[sel], 1)
    resid = h[sel] - (slope * r[sel] + icpt)
    return edge, float(slope), float(icpt), sel, float(np.sqrt(np.mean(resid**2)))


MEASURED_EDGE_FRACTION = 0.05  # a measured profile's heap ends where its surface falls below this fraction of its height


def compare_heap(reference, heap: dict) -> dict:
    """The run's heap against a measured profile (:class:`mulchwarp.reference.HeapProfile`): the measured angle from
    a line fitted to its flank by the run's rule (FIT_RANGE of the heap's radius, the heap standing where its surface is
    higher than the run's ``heap_min_height_m``, HEAP_MIN_DIAMETERS of its grains), the differences of the angles,
    heights and radii (run minus measured), and the rms height difference over the radii both profiles cover. A run
    compared with its own profile differs by 0. (A heap without ``heap_min_height_m``, from before round 2 session
    28: the measured heap ends where its surface falls below 5 % of its height.)"""
    r, h = reference.radius_m, reference.height_m
    low = heap.get("heap_min_height_m")
    ok = h > (low if low is not None else MEASURED_EDGE_FRACTION * h.max())
    out = {"file": reference.path, "heap_height_m": float(h.max())}
    if ok.sum() < 3:
        out["no_fit"] = (f"fewer than 3 points of the measured profile stand higher than {low * 1e3:.3g} mm ({HEAP_MIN_DIAMETERS:g} of the "
                         "run's grain diameters, below which the run counts its surface as loose grains, not heap)" if low is not None else
                         f"fewer than 3 points of the measured profile stand above {100 * MEASURED_EDGE_FRACTION:g} % of its height")  # fmt: skip
        return out
    edge, slope, icpt, sel, rms = fit_flank(r, h, ok)
    angle = math.degrees(math.atan(-slope))
    out.update(angle_deg=angle, heap_radius_m=edge, fit_points=int(sel.sum()), fit_rms_m=rms, fit_line=[slope, icpt],
               angle_difference_deg=heap["angle_deg"] - angle, heap_height_difference_m=heap["heap_height_m"] - float(h.max()),
               heap_radius_difference_m=heap["heap_radius_m"] - edge)  # fmt: skip
    rc = np.asarray(heap["profile_r_m"], dtype=float)
    top = np.array([np.nan if v is None else v for v in heap["profile_top_m"]], dtype=float)
    fine = np.isfinite(top) & (rc >= r.min()) & (rc <= r.max())
    if fine.any():
        out["rms_height_difference_m"] = float(np.sqrt(np.mean((top[fine] - np.interp(rc[fine], r, h)) ** 2)))
        out["common_radius_range_m"] = [float(rc[fine].min()), float(rc[fine].max())]
    return out


def heap_residuals(comparison: dict) -> dict:
    """A heap's residuals for ``mulchwarp fit`` from :func:`compare_heap`'s result: the angle difference over the
    measured angle, and the rms height difference over the measured heap's height. 1 where the run gives none."""
    angle, d_angle = comparison.get("angle_deg"), comparison.get("angle_difference_deg")
    height, rms = comparison.get("heap_height_m"), comparison.get("rms_height_difference_m")
    return {"reference_angle": d_angle / angle if d_angle is not None and angle else 1.0,
            "reference_profile": rms / height if rms is not None and height else 1.0}  # fmt: skip


def heap_on_base(pos: np.ndarray, radii: np.ndarray, free: np.ndarray) -> dict:
    """:func:`repose_angle` of the free particles, heights measured from the top of the rough base (the fixed ones)."""
    floor = float((pos[~free, 2] + radii[~free]).max()) if (~free).any() else 0.0
    heap = repose_angle(pos[free] - [0.0, 0.0, floor], radii[free])
    heap["base_top_m"] = floor
    # how far the grains ran out: the mean distance of the free ones from the axis (every grain counts, so it stays
    # meaningful on heaps a few grains high, where a fitted slope is mostly the grains' own roughness)
    heap["mean_grain_radius_from_axis_m"] = float(np.hypot(pos[free, 0], pos[free, 1]).mean()) if free.any() else 0.0
    return heap


def summarize(setup, result, resolved: dict, reference, out: Path) -> dict:
    state = result.final_state
    model = setup.model
    pos = state.soil_pos.numpy() if state is not None else None
    if pos is None:
        from ..usd import read_run_usd

        run = read_run_usd(out)
        pos, radii = run.soil_pos_m[-1].astype(np.float64), run.soil_radius_m
    else:
        radii = model.soil.radius_np
    free = ~model.soil.soil.fixed
    heap = heap_on_base(pos, radii, free)
    f = result.column("force_N")
    summary = {
        **common_summary(result, model, float(np.abs(f).max()) if f.size else 0.0, resolved, out, warn=False),
        **{k: v for k, v in heap.items()},
        # an interrupted (or diverged) run's heap is where the run stopped: the tube may still hold the soil
        "heap_finished": result.status not in ("interrupted", "diverged"),
        "particles": int(free.sum()),
        "base_particles": int((~free).sum()),
        "soil": {"friction": setup.config.soil_friction, "rolling_friction": setup.config.soil_rolling_friction,
                 "restitution": setup.config.soil_restitution, "cohesion_J_m3": setup.config.soil_cohesion_J_m3,
                 "particle_radius_m": setup.config.particle_radius_m, "youngs_modulus_Pa": setup.config.soil_youngs_modulus_Pa},  # fmt: skip
        "max_soil_body_overlap_ratio": float(result.column("soil_body_overlap_ratio").max()) if f.size else 0.0,
        "particle_steps_per_second": result.steps * model.soil.count / result.wall_s if result.wall_s > 0 else None,
    }
    if reference is not None:
        summary["reference"] = compare_heap(reference, heap)
    return summary


def write_pictures(setup, result, summary: dict, out: Path, reference=None) -> None:
    from ..outputs import _pyplot, contact_warning, mark_warning, save_figure

    plt = _pyplot()

    rc = np.array(summary["profile_r_m"])
    h = np.array([np.nan if v is None else v for v in summary["profile_top_m"]])
    slope, icpt = summary["fit_line"]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(rc * 1e3, h * 1e3, "o", color="tab:brown", label="heap surface (highest top per ring)")
    edge = summary["heap_radius_m"]
    xx = np.array([FIT_RANGE[0] * edge, FIT_RANGE[1] * edge])
    ax.plot(xx * 1e3, (slope * xx + icpt) * 1e3, "k-", label=f"fit: {summary['angle_deg']:.1f} deg")
    if reference is not None:  # the measured profile and its fit by the same rule
        ax.plot(reference.radius_m * 1e3, reference.height_m * 1e3, "s", ms=4, mfc="none", color="tab:blue",
                label=f"measured ({Path(reference.path).name})")  # fmt: skip
        ref = summary.get("reference", {})
        if "fit_line" in ref:
            m, c = ref["fit_line"]
            rr = np.array([FIT_RANGE[0] * ref["heap_radius_m"], FIT_RANGE[1] * ref["heap_radius_m"]])
            ax.plot(rr * 1e3, (m * rr + c) * 1e3, "--", color="tab:blue", label=f"measured fit: {ref['angle_deg']:.1f} deg")
    ax.set_xlabel("distance from the axis [mm]")
    ax.set_ylabel("height [mm]")
    ax.set_aspect("equal")
    ax.set_title(f"angle of repose (lifting cylinder): {summary['angle_deg']:.1f} deg, mu {summary['soil']['friction']:g}, "
                 f"mu_r {summary['soil']['rolling_friction']:g}", fontsize=9)  # fmt: skip
    ax.legend(fontsize=8)
    mark_warning(fig, contact_warning(summary))
    save_figure(fig, out / "profile.png")
    plt.close(fig)
    try:
        from ..usd import read_run_usd

        run = read_run_usd(out)
    except Exception:  # noqa: BLE001 - no USD (--no-usd): the profile is the picture
        return
    if run.soil_pos_m is None or not run.frame_count:
        return
    picks = sorted({0, run.frame_count // 3, 2 * run.frame_count // 3, run.frame_count - 1})
    fig, axes = plt.subplots(1, len(picks), figsize=(3.2 * len(picks), 3.2), sharey=True)
    for ax, k in zip(np.atleast_1d(axes), picks):
        p = run.soil_pos_m[k]
        ax.scatter(p[:, 0] * 1e3, p[:, 2] * 1e3, s=3, color="tab:brown")
        ax.set_title(f"t = {run.time_s[k] * 1e3:.0f} ms", fontsize=9)
        ax.set_xlabel("x [mm]")
        ax.set_aspect("equal")
    np.atleast_1d(axes)[0].set_ylabel("z [mm]")
    fig.suptitle("lifting-cylinder test, side view (x-z)", fontsize=10)
    save_figure(fig, out / "side.png")
    plt.close(fig)


def format_summary(summary: dict) -> str:
    return "\n".join([
        f"status: {summary['status']} ({summary['message']})",
        ("" if summary.get("heap_finished", True) else f"the heap is not finished (the run was {summary['status']}); so far: ") +
        f"angle of repose {summary['angle_deg']:.1f} deg (fit over {summary['fit_rings']} rings, rms {summary['fit_rms_m'] * 1e3:.2f} mm); "
        f"heap {summary['heap_height_m'] * 1e3:.1f} mm high, {summary['heap_radius_m'] * 1e3:.1f} mm radius",
        f"{summary['particles']} particles, mu {summary['soil']['friction']:g}, mu_r {summary['soil']['rolling_friction']:g}",
        *_reference_lines(summary.get("reference")),
        f"{summary['steps']} steps in {summary['wall_time_s']:.1f} s = {summary['steps_per_second']:.4g} steps/s "
        f"({summary['particle_steps_per_second']:.3g} particle-steps/s) on {summary['device']}",
    ])  # fmt: skip


def _reference_lines(ref: dict | None) -> list:
    if not ref:
        return []
    if "angle_deg" not in ref:
        return [f"measured profile {Path(ref['file']).name}: {ref.get('no_fit', 'no fit')}"]
    rms = f", rms height difference {ref['rms_height_difference_m'] * 1e3:.2f} mm" if "rms_height_difference_m" in ref else ""
    return [f"measured profile {Path(ref['file']).name}: {ref['angle_deg']:.1f} deg, {ref['heap_height_m'] * 1e3:.1f} mm high; "
            f"the run {ref['angle_difference_deg']:+.1f} deg, {ref['heap_height_difference_m'] * 1e3:+.1f} mm{rms}"]  # fmt: skip


PROTOCOL = register(
    Protocol(
        name="repose",
        title="angle of repose, lifting-cylinder test (DEM soil calibration)",
        help="angle of repose of the soil by the lifting-cylinder test",
        config_cls=ReposeConfig,
        build=build,
        summarize=summarize,
        write_pictures=write_pictures,
        format_summary=format_summary,
        headline=("angle_deg", "heap_height_m", "mean_grain_radius_from_axis_m"),
        animation_view="side",
        read_reference=read_heap_profile,
        reference_residuals=heap_residuals,
        reference_help="measured heap profile (radius_m or radius_mm, height_m or height_mm: the surface's height above the "
        "plate against the distance from the axis) to overlay on profile.png and compare: its angle by the same fit",
    )
)
run = PROTOCOL.run
