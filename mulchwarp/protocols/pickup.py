"""Residual-film recovery: a spring tine drawn through a soil bin lifts the film lying on it, or tears it.

The bin (``--bin-length-mm`` 120 x ``--bin-width-mm`` 50, planes) holds ``--soil-depth-mm`` (15) of poured soil; a film
(``--film-mm`` 50 x 30 of the paper's PE) lies on it with its two long edges buried under
``--edge-cover-mm`` (5) of soil rained over bands ``--edge-band-mm`` (5) wide, as mulch film is
laid with its edges in furrows. The tine is a bent round spring tooth of ``--tine-diameter-mm``
(6) bar: a vertical shank and a 12 mm tip bent forward and 5 mm down, its point at
``--depth-mm`` (5) below the soil surface (negative: above it). It is lowered 8 mm into its working depth 10 mm
before the film, drawn forward (+x) at ``--speed-km-h`` (5) to 10 mm past the film, then
lifted 30 mm, all at that speed. Gravity is on. The burial is prepared once with the film's mass scaled x100 (to
settle fast) and cached; the run itself has the real masses (``--mass-scale``, default 1).

curve.csv: the tine's draft and vertical force (film and soil on both of its parts), the
film mass fraction lifted above the surface by ``--lift-mm`` (10), broken bonds, fragments
(connected pieces of intact bonds with 3 or more nodes). summary.json: the fraction lifted,
the fraction left on or in the soil, fragment count and size distribution, peak and mean
draft, soil moved (particles displaced more than a diameter), largest penetrations.

``--preview``: an 80 x 24 mm bin, 12 mm deep, a 20 x 12 mm film (what the tests run).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..bodies import Motion, mesh_shape
from ..config import FilmRunConfig
from ..errors import InputError, require_finite_positive
from ..fields import MM, param
from ..film import Film, rectangle_film
from ..outputs import _pyplot, pick_frames, plot_morphology, save_figure
from ..protocol import ProtocolSetup, ProtocolSpec, common_summary, intact_components
from ..soilconfig import SoilFields
from . import Protocol, register

KM_H = 1.0 / 3.6
TIP_FORWARD_M, TIP_DROP_M = 12e-3, 5e-3
RISE_M = 0.03
DROP_M = 8e-3  # the tine is lowered this far into its working depth before it moves forward
LEAD_M = 10e-3  # the tine starts this far before the film and ends this far past it
PREVIEW = dict(bin_length_m=0.08, bin_width_m=0.024, soil_depth_m=0.012, film_length_m=0.02, film_width_m=0.012, edge_band_m=0.003,
               edge_cover_m=0.004)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class PickupConfig(SoilFields, FilmRunConfig):
    """Tine-pickup scene inputs (SI)."""

    bin_length_m: float = param(0.12, "--bin-length-mm", MM, "bin length along the tine's travel [mm] (default 120)", kind="positive", group="protocol")
    bin_width_m: float = param(0.05, "--bin-width-mm", MM, "bin width [mm] (default 50)", kind="positive", group="protocol")
    soil_depth_m: float = param(0.015, "--soil-depth-mm", MM, "soil depth under the film [mm] (default 15)", kind="positive", group="protocol")
    film_length_m: float = param(0.05, "--film-length-mm", MM, "film length along the travel [mm] (default 50)", kind="positive", group="protocol")
    film_width_m: float = param(0.03, "--film-width-mm", MM, "film width [mm] (default 30)", kind="positive", group="protocol")
    edge_band_m: float = param(0.005, "--edge-band-mm", MM, "width of the buried band along each long edge [mm] (default 5)", kind="positive",
                               group="protocol")  # fmt: skip
    edge_cover_m: float = param(0.005, "--edge-cover-mm", MM, "soil over the buried edges [mm] (default 5)", kind="positive", group="protocol")
    tine_diameter_m: float = param(0.006, "--tine-diameter-mm", MM, "diameter of the tine's bar [mm] (default 6)", kind="positive",
                                   group="protocol")  # fmt: skip
    working_depth_m: float = param(0.005, "--depth-mm", 1e-3, "depth of the tine's point below the soil surface [mm] (default 5; negative: above)",
                                   kind="any", group="protocol")  # fmt: skip
    speed_m_s: float = param(5.0 * KM_H, "--speed-km-h", KM_H, "forward speed [km/h] (default 5; recovery machines work at 3-7)", kind="positive",
                             group="protocol")  # fmt: skip
    lift_height_m: float = param(0.01, "--lift-mm", MM, "film counts as lifted this far above the soil surface [mm] (default 10)",
                                 kind="positive", group="protocol")  # fmt: skip
    preview: bool = param(False, "--preview", None, "a tiny bin (80 x 24 x 12 mm, 20 x 12 mm film) that runs in about a minute", kind="bool",
                          group="protocol")  # fmt: skip
    soil_tool_stiffness: float = param(10.0, "--soil-tool-stiffness", 1.0, "soil-tool and soil-wall contact stiffness as a multiple of the "
                                       "soil's Hertz stiffness, 1-1000 (default 10 here: grains pushed at 5 km/h stay out of the tine)",
                                       kind="positive", group="soil")  # fmt: skip
    speedup: float = param(1.0, "--speedup", 1.0, "speed-up of the tine (default 1)", kind="positive", group="numerics")
    gravity_m_s2: float = param(9.81, "--gravity", 1.0, "gravity along -z [m/s^2] (default 9.81)", kind="positive", group="film")
    damping: float = param(0.0, "--damping", 1.0, "Cundall damping of the film's nodes (default 0)", kind="nonnegative", group="numerics")
    frames: int = param(200, "--frames", None, "output rows in curve.csv (default 200)", kind="int", group="numerics")
    bond_strength_Pa: float = param(9.9e6, "--bond-strength-mpa", 1e6, "per-bond strength [MPa] (default 9.9, as the tensile test)",
                                    kind="positive")  # fmt: skip

    def __post_init__(self):
        super().__post_init__()
        for name in ("bin_length_m", "bin_width_m", "soil_depth_m", "film_length_m", "film_width_m", "edge_band_m", "edge_cover_m",
                     "tine_diameter_m", "speed_m_s", "lift_height_m"):  # fmt: skip
            require_finite_positive(name, getattr(self, name))
        g = self.geometry()
        room = 2.0 * (LEAD_M + TIP_FORWARD_M + self.tine_diameter_m)  # the tine's knee trails its point; it starts and ends inside
        if g["film_length_m"] + room > g["bin_length_m"]:
            raise InputError(f"bin_length_m ({g['bin_length_m']:g} m) must be at least the film's length plus {room:g} m for the tine")
        if g["film_width_m"] + 2 * g["edge_band_m"] >= g["bin_width_m"]:
            raise InputError("the film and its buried bands must be narrower than the bin")
        if g["soil_depth_m"] < 2 * self.r_max_m:
            raise InputError(f"soil_depth_m must be at least one particle diameter ({2 * self.r_max_m:g} m)")
        deepest = g["soil_depth_m"] - 0.5 * self.tine_diameter_m - 2.0 * self.r_max_m
        if self.working_depth_m > deepest:
            raise InputError(f"working_depth_m ({self.working_depth_m * 1e3:g} mm) must leave a particle diameter of soil under the tine: "
                             f"at most soil depth - tine radius - {2e3 * self.r_max_m:g} mm = {deepest * 1e3:.3g} mm here (a tine on the "
                             f"floor grinds grains into itself)")  # fmt: skip

    def geometry(self) -> dict:
        g = {k: getattr(self, k) for k in ("bin_length_m", "bin_width_m", "soil_depth_m", "film_length_m", "film_width_m", "edge_band_m",
                                           "edge_cover_m")}  # fmt: skip
        if self.preview:
            g.update(PREVIEW)
        return g


def segment_capsule(p0, p1, radius_m: float):
    """A capsule mesh (trimesh) of radius radius_m around the segment p0-p1."""
    import trimesh

    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    m = trimesh.creation.capsule(height=length, radius=radius_m, count=[16, 16])
    m.apply_translation((0.0, 0.0, 0.5 * length))  # from z = 0 to z = length
    z = np.array([0.0, 0.0, 1.0])
    d = axis / length
    v = np.cross(z, d)
    s, c = np.linalg.norm(v), float(np.dot(z, d))
    if s > 1e-12:
        k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
        rot = np.eye(3) + s * k + (1 - c) * (k @ k)
    else:
        rot = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    tf = np.eye(4)
    tf[:3, :3] = rot
    tf[:3, 3] = p0
    m.apply_transform(tf)
    return m


def _prep_key(cfg: PickupConfig) -> str:
    from ..soilbed import scene_key

    skip = {"working_depth_m", "speed_m_s", "tine_diameter_m", "lift_height_m", "frames", "usd_every", "usd_soil_every", "usd_display_width_m",
            "speedup", "dt_s", "damping", "pace_max"}  # fmt: skip
    return scene_key(cfg, skip, __file__)


def _scene(cfg: PickupConfig, base, mass_scale: float):
    """(film, builder without the tine, surface height) of the laid film with buried edges on the base bed."""
    from ..soil import Soil
    from ..soilbed import BedSpec, box_walls, starting_cloud

    g = cfg.geometry()
    length, width = g["bin_length_m"], g["bin_width_m"]
    x0 = 0.5 * (length - g["film_length_m"])
    y0 = 0.5 * (width - g["film_width_m"])
    pos, radii = base.positions_m, base.radii_m
    under = (pos[:, 0] > x0 - cfg.r_max_m) & (pos[:, 0] < x0 + g["film_length_m"] + cfg.r_max_m) & (pos[:, 1] > y0 - cfg.r_max_m) \
        & (pos[:, 1] < y0 + g["film_width_m"] + cfg.r_max_m)  # fmt: skip
    z_film = float((pos[under, 2] + radii[under]).max()) + 0.2e-3
    sheet = rectangle_film(g["film_width_m"], g["film_length_m"], cfg.spacing_m, cfg.topology)
    film = Film(sheet.node_pos_m + np.array([x0, y0, z_film]), sheet.facet_nodes, sheet.bond_nodes, sheet.facet_bonds, sheet.topology,
                sheet.spacing_m)  # fmt: skip
    material, pair, film_pair = cfg.soil_parts()
    covers, cover_r = [pos], [radii]
    band = g["edge_band_m"] + 2.0 * cfg.r_max_m  # the furrow: a little wider than the band of film it buries
    for k, yb in enumerate((y0 - 2.0 * cfg.r_max_m, y0 + g["film_width_m"] - g["edge_band_m"])):
        spec = BedSpec(g["film_length_m"] + 4 * cfg.r_max_m, band, g["edge_cover_m"], cfg.particle_radius_m, cfg.radius_spread, material, pair,
                       pair, seed=cfg.seed + 1 + k)  # fmt: skip
        c, cr = starting_cloud(spec, z0_m=z_film + 0.3e-3, rng=np.random.default_rng(cfg.seed + 1 + k))
        covers.append(c + np.array([x0 - 2 * cfg.r_max_m, yb, 0.0]))
        cover_r.append(cr)
    soil = Soil(np.concatenate(covers), np.concatenate(cover_r), material, soil_soil=pair, soil_body=cfg.body_pair(), soil_film=film_pair)
    from ..model import ModelBuilder

    builder = ModelBuilder(film, cfg.material(), cfg.make_bond_law(g["film_width_m"]), mass_scale=mass_scale)
    builder.strength_scatter = cfg.strength_scatter()
    builder.add_soil(soil)
    box_walls(builder, length, width, friction=cfg.soil_friction)
    return film, builder, z_film


def _tine(cfg: PickupConfig, z_surface: float, y_mid: float, x_start: float):
    """The tine's two parts (shank, tip) as meshes, its point at the working depth under ``z_surface``, and that point [m]."""
    r = 0.5 * cfg.tine_diameter_m
    point = np.array([x_start, y_mid, z_surface - cfg.working_depth_m])
    knee = point - np.array([TIP_FORWARD_M, 0.0, -TIP_DROP_M])
    top = knee + np.array([0.0, 0.0, 0.04])
    return mesh_shape(segment_capsule(knee, top, r)), mesh_shape(segment_capsule(knee, point, r)), point


def _relax_film(model, solver, state, control, steps: int = 20_000) -> None:
    """Damped steps (Cundall 0.7 on film and soil) until the film's kinetic energy is tiny, at most ``steps``."""
    damping, soil_damping = solver.damping, solver.soil.damping
    solver.set_damping(0.7, 0.3)
    dt = 0.9 * model.stable_time_step()
    scale = model.total_mass_kg * 1e-6  # kinetic energy of the film moving at 1 mm/s
    for _ in range(max(1, steps // 1000)):
        solver.advance(state, control, dt, 1000)
        if solver.measure(state, control).kinetic_energy_J < 0.5 * scale:
            break
    solver.set_damping(damping, soil_damping)


def build(config: PickupConfig | None = None, log=print) -> ProtocolSetup:
    cfg = config or PickupConfig()
    from ..soilbed import BedSpec, cache_dir, load_bed, load_prepared, pour_bed, settle_and_keep
    from ..solver import Solver

    g = cfg.geometry()
    material, pair, _ = cfg.soil_parts()
    key = _prep_key(cfg)
    bed_path = cache_dir() / f"pickup_base_{key}.npz"
    if bed_path.exists():
        base = load_bed(bed_path)
    else:
        log(f"pickup: pouring the bin ({g['bin_length_m'] * 1e3:.0f} x {g['bin_width_m'] * 1e3:.0f} x {g['soil_depth_m'] * 1e3:.0f} mm)")
        base = pour_bed(BedSpec(g["bin_length_m"], g["bin_width_m"], g["soil_depth_m"], cfg.particle_radius_m, cfg.radius_spread, material,
                                pair, cfg.body_pair(), seed=cfg.seed, settle_time_s=0.6), device=cfg.device)  # fmt: skip
        bed_path.parent.mkdir(parents=True, exist_ok=True)
        base.save(bed_path)
    film, builder, z_film = _scene(cfg, base, cfg.mass_scale)
    z_surface = float(base.stats["surface_height_m"])
    x0 = 0.5 * (g["bin_length_m"] - g["film_length_m"])
    x_start = x0 - LEAD_M
    travel = g["film_length_m"] + 2 * LEAD_M
    # the tine enters the soil ahead of the film: it starts DROP_M above its working depth and is lowered there,
    # then drawn forward, then lifted (all at the forward speed)
    shank, tip, point = _tine(cfg, z_surface + DROP_M, 0.5 * g["bin_width_m"], x_start)
    speed = cfg.speed_m_s * cfg.speedup
    t0 = DROP_M / speed
    t1 = t0 + travel / speed
    t2 = t1 + RISE_M / speed
    pivot = tuple(point.tolist())
    down = point - [0.0, 0.0, DROP_M]
    motion = Motion(pivot_m=pivot, keyframes=((0.0, pivot, (0, 0, 0)), (t0, tuple(down.tolist()), (0, 0, 0)),
                                              (t1, tuple((down + [travel, 0, 0]).tolist()), (0, 0, 0)),
                                              (t2, tuple((down + [travel, 0, RISE_M]).tolist()), (0, 0, 0))))  # fmt: skip
    builder.add_body("tine_shank", shank, motion, friction=cfg.film_friction)
    builder.add_body("tine_tip", tip, motion, friction=cfg.film_friction)
    model = builder.finalize(cfg.device)
    solver = Solver(model, damping=cfg.damping, gravity_m_s2=(0.0, 0.0, -cfg.gravity_m_s2), self_contact=cfg.self_contact)
    # the burial: settled once on a twin model whose film is 100 x heavier (a 10x longer step), kept on disk
    path = cache_dir() / f"pickup_{key}.npz"
    kept = load_prepared(path, model)
    if kept is None:
        _, twin_builder, _ = _scene(cfg, base, 100.0)
        # the tine stands 0.2 m above the bin while the edges settle (the same bodies, so the state fits the run's model)
        up = np.array([0.0, 0.0, 0.2])
        away_shank, away_tip, _ = _tine(cfg, z_surface + DROP_M + 0.2, 0.5 * g["bin_width_m"], x_start)
        twin_builder.add_body("tine_shank", away_shank, Motion(pivot_m=tuple((point + up).tolist())))
        twin_builder.add_body("tine_tip", away_tip, Motion(pivot_m=tuple((point + up).tolist())))
        twin = twin_builder.finalize(cfg.device)
        # gravity on the film too: it drapes into the hollows of the surface while the edges settle (it falls as fast
        # whatever its mass; its weight, 0.9 Pa at x100, is nothing to the soil)
        twin_solver = Solver(twin, gravity_m_s2=(0.0, 0.0, -cfg.gravity_m_s2))
        spec = BedSpec(g["bin_length_m"], g["bin_width_m"], g["soil_depth_m"], cfg.particle_radius_m, cfg.radius_spread, material, pair, cfg.body_pair(),
                       settle_time_s=0.3)  # fmt: skip
        twin_path = cache_dir() / f"pickup_twin_{key}.npz"
        settle_and_keep(twin_path, twin, twin_solver, spec, "pickup: laying the film and burying its edges", log)
        state, control, info = load_prepared(twin_path, model)
        # the film, 100 x lighter now, relaxes in this model (damped) before the clock starts
        _relax_film(model, solver, state, control)
        from ..checkpoint import save_checkpoint
        from ..soilbed import reset_clock

        reset_clock(state)
        save_checkpoint(path, state, control, metadata=info)
        kept = load_prepared(path, model)
    state, control, info = kept
    # the twin's tine stood aside: put this tine's pose back to its start (the prepared soil and film stay)
    for name in ("body_pivot", "body_pivot_prev"):
        getattr(state, name).assign(model.bodies.pivot0_np)
    eye = np.tile(np.eye(3), (model.bodies.count, 1, 1))
    state.body_rotation.assign(eye)
    state.body_rotation_prev.assign(eye)
    dt = cfg.dt_s if cfg.dt_s is not None else cfg.dt_safety * solver.stable_dt_s
    model.check_time_step(dt)
    film_mass = model.node_mass_np
    lifted = z_surface + cfg.lift_height_m
    fixed_ids = np.arange(model.node_count)

    def lifted_fraction(ctx) -> float:
        return float(film_mass[ctx.node_pos_m[:, 2] > lifted].sum() / film_mass.sum())

    def fragments(ctx) -> float:
        comp = intact_components(model, ctx.bond_intact)
        return float(np.count_nonzero(np.bincount(comp, minlength=1) >= 3))

    def tine_force(axis: int, sign: float):
        def f(ctx) -> float:
            m = ctx.measurement
            total = 0.0
            for b in ("tine_shank", "tine_tip"):
                total += m.body_force_N[b][axis] + (m.soil["body_force_N"][b][axis] if m.soil is not None else 0.0)
            return sign * total  # draft: the resistance against the forward (+x) motion, positive

        return f

    del fixed_ids
    spec = ProtocolSpec(
        name="pickup",
        model=model,
        solver=solver,
        control=control,
        pull_clamp=None,
        anchor_clamp=None,
        clamp_velocity_m_s={},
        gauge_length_m=travel,  # "elongation" = time x speed / travel (1 at the end of the pass)
        dt_s=dt,
        max_elongation=t2 * speed / travel,  # "elongation": time x speed / travel
        frame_count=cfg.frames,
        usd_every=cfg.usd_every,
        tail_elongation=0.0,
        tail_wave_transits=0.0,
        dense_until_elongation=0.0,
        columns={"tine_draft_N": tine_force(0, -1.0), "tine_vertical_N": tine_force(2, 1.0), "film_lifted_fraction": lifted_fraction,
                 "fragments": fragments, "tine_x_m": lambda ctx: float(ctx.state.body_pivot.numpy()[-1, 0]),
                 "tine_z_m": lambda ctx: float(ctx.state.body_pivot.numpy()[-1, 2])},  # fmt: skip
        load_body="tine_tip",
        body_velocity_m_s={"tine_tip": (speed, 0.0, 0.0), "tine_shank": (speed, 0.0, 0.0)},
        initial_state=state,
        usd_soil_every=cfg.usd_soil_every,
    )
    setup = ProtocolSetup(cfg, film, model, solver, control, spec)
    setup.scene = dict(info, surface_height_m=z_surface, film_height_m=z_film, travel_m=travel, enter_time_s=t0, pass_time_s=t1, lift_time_s=t2)
    return setup


def summarize(setup, result, resolved: dict, reference, out: Path) -> dict:
    cfg, model = setup.config, setup.model
    scene = getattr(setup, "scene", {})
    t = result.column("time_s")
    draft = result.column("tine_draft_N")
    lifted = result.column("film_lifted_fraction")
    state = result.final_state
    mass = model.node_mass_np
    surface = float(scene.get("surface_height_m", 0.0))
    if state is not None:
        intact, pos = state.bond_intact(), state.node_pos.numpy()
    elif result.frames:
        intact, pos = result.frames[-1].bond_intact, result.frames[-1].node_pos_m
    else:  # a replot of a --no-usd run: the last row of curve.csv only
        intact, pos = None, None
    if intact is not None:
        comp = intact_components(model, intact)
        sizes = np.bincount(comp, weights=mass)
        pieces = sizes[np.bincount(comp) >= 3]
        high = pos[:, 2] > surface + cfg.lift_height_m
    else:
        sizes = np.array([mass.sum()])
        pieces = np.array([])
        last = float(lifted[-1]) if lifted.size else 0.0
        high = np.zeros(len(mass), bool)
        high[: int(round(last * len(mass)))] = True  # only the fraction is known
    moved = None
    if state is not None and model.soil is not None:
        d = np.linalg.norm(state.soil_pos.numpy() - model.soil.soil.positions_m, axis=1)
        moved = int(np.count_nonzero(d > 2.0 * cfg.particle_radius_m))
    in_pass = (t >= float(scene.get("enter_time_s", 0.0))) & (t <= float(scene.get("pass_time_s", np.inf)))
    f = result.column("force_N")
    summary = {
        **common_summary(result, model, float(np.abs(f).max()) if f.size else 0.0, resolved, out, warn=False),
        "lifted_fraction": float(mass[high].sum() / mass.sum()),
        "left_in_soil_fraction": float(mass[~high].sum() / mass.sum()),
        "lift_height_m": cfg.lift_height_m,
        "fragments": int(pieces.size) if intact is not None else int(result.column("fragments")[-1]),
        "fragment_mass_fractions": sorted((pieces / mass.sum()).round(6).tolist(), reverse=True),
        "film_mass_kg": float(mass.sum()),
        "fragment_mass_sum_kg": float(sizes.sum()),
        "broken_bonds": int((~intact).sum()) if intact is not None else int(result.column("broken_bonds")[-1]),
        "peak_draft_N": float(draft.max()) if draft.size else 0.0,
        "mean_draft_N": float(draft[in_pass].mean()) if in_pass.any() else 0.0,
        "peak_lifted_fraction": float(lifted.max()) if lifted.size else 0.0,
        "soil_particles_moved": moved,
        "soil_particles": int(model.soil.count),
        "max_penetration_m": float(result.column("max_penetration_m").max()) if f.size else 0.0,
        "max_soil_body_overlap_ratio": float(result.column("soil_body_overlap_ratio").max()) if f.size else 0.0,
        "max_soil_film_overlap_ratio": float(result.column("soil_film_overlap_ratio").max()) if f.size else 0.0,
        "scene": {k: v for k, v in scene.items() if k != "core_box_m"},
        "working_depth_m": cfg.working_depth_m,
        "speed_m_s": cfg.speed_m_s * cfg.speedup,
    }
    return summary


def write_pictures(setup, result, summary: dict, out: Path, reference=None) -> None:
    plt = _pyplot()
    t = result.column("time_s")
    if not t.size:
        return
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    a.plot(t * 1e3, result.column("tine_draft_N"), label="draft (film + soil)")
    a.plot(t * 1e3, result.column("tine_vertical_N"), label="vertical")
    a.set_ylabel("tine force [N]")
    a.legend(fontsize=8)
    b.plot(t * 1e3, result.column("film_lifted_fraction"), color="tab:green", label="film mass lifted")
    b.plot(t * 1e3, result.column("fragments") / max(1.0, result.column("fragments").max()), color="tab:red", alpha=0.6,
           label=f"fragments (/ {int(result.column('fragments').max())})")  # fmt: skip
    b.set_xlabel("time [ms]")
    b.set_ylabel("fraction")
    b.legend(fontsize=8)
    cfg = setup.config
    fig.suptitle(f"tine pickup: {cfg.tine_diameter_m * 1e3:g} mm tine at {cfg.working_depth_m * 1e3:g} mm, {cfg.speed_m_s * 3.6:g} km/h: "
                 f"{100 * summary['lifted_fraction']:.0f}% lifted, {summary['fragments']} pieces", fontsize=9)  # fmt: skip
    save_figure(fig, out / "curve.png")
    plt.close(fig)
    if result.frames:
        last = result.frames[-1].elongation
        frames = pick_frames(result.frames, [0.0, 0.5, 1.0, last], ["start", "half-way", "end of pass", "lifted"])
        load = setup.model.bond_load_per_strain_np
        plot_morphology(out / "side.png", setup.film, frames, "tine pickup (side, x-z)", view=(0, 2), bond_load_per_strain=load)
        plot_morphology(out / "top.png", setup.film, frames, "tine pickup (top, x-y)", view=(0, 1), bond_load_per_strain=load)


def format_summary(summary: dict) -> str:
    return "\n".join([
        f"status: {summary['status']} ({summary['message']})",
        f"film lifted {100 * summary['lifted_fraction']:.1f}% (above the surface + {summary['lift_height_m'] * 1e3:g} mm), "
        f"left on/in the soil {100 * summary['left_in_soil_fraction']:.1f}%; {summary['fragments']} pieces, {summary['broken_bonds']} broken bonds",
        f"draft peak {summary['peak_draft_N']:.3g} N, mean {summary['mean_draft_N']:.3g} N; soil moved: {summary['soil_particles_moved']} of "
        f"{summary['soil_particles']} particles",
        f"largest penetration: film into the tine {summary['max_penetration_m'] * 1e6:.2g} um, soil into bodies "
        f"{100 * summary['max_soil_body_overlap_ratio']:.2g}% r, soil into film {100 * summary['max_soil_film_overlap_ratio']:.2g}% r",
        f"{summary['steps']} steps in {summary['wall_time_s']:.1f} s = {summary['steps_per_second']:.4g} steps/s on {summary['device']}",
    ])  # fmt: skip


PROTOCOL = register(
    Protocol(
        name="pickup",
        title="residual-film recovery: a spring tine drawn through soil under a film with buried edges",
        help="a tine drawn through a soil bin picks up (or tears) the film lying on it",
        config_cls=PickupConfig,
        build=build,
        summarize=summarize,
        write_pictures=write_pictures,
        format_summary=format_summary,
        animation_view="side",
    )
)
run = PROTOCOL.run
