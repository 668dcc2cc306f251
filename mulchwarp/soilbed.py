"""Soil beds: rain particles into a box, let them settle under gravity, measure, save and load.

::

    bed = pour_bed(BedSpec(length_m=0.06, width_m=0.04, depth_m=0.02))
    bed.save("bed.npz")             # positions, radii, box, parameters and the measured packing
    bed = load_bed("bed.npz")
    soil = bed.soil()               # a mulchwarp.soil.Soil at rest, for ModelBuilder.add_soil

A film on the bed, or buried in it (then settle the whole model with :func:`settle`)::

    film = lay_film(rectangle_film(0.02, 0.04, 1e-3), bed.positions_m, bed.radii_m, origin_xy_m=(0.01, 0.01))
    cover, cover_r = cover_cloud(bed.spec, (0.0, 0.0), (bed.spec.length_m, bed.spec.width_m), depth_m=0.01,
                                 z0_m=film.bounds_m[1, 2] + 0.3e-3)
    soil = Soil(np.concatenate([bed.positions_m, cover]), np.concatenate([bed.radii_m, cover_r]), ...)

The box is a floor at z = 0 and four walls (planes) around [0, L] x [0, W]. Particles
start on a jittered lattice above the floor (a loose cloud, 2.3 radii apart) and fall
under gravity until the kinetic energy per particle is below ``settle_energy_ratio`` of
m g r (or ``settle_time_s`` runs out). Porosity is measured in the bed's core: away from
the walls and the floor by two largest radii, below the surface by three, as the volume
fraction outside every sphere (Monte Carlo over 200k points, +-0.2 %); a bed too shallow for that core is measured between
10 % and 90 % of its depth (``measured_in_core`` false).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from .errors import InputError, require_finite_positive, require_range
from .soil import ContactPair, Soil, SoilMaterial

GRAVITY_M_S2 = 9.81


@dataclasses.dataclass(frozen=True)
class BedSpec:
    """A bin of soil to pour (SI).

    Attributes:
        length_m, width_m: the box's inside [0, L] x [0, W] [m].
        depth_m: the settled depth aimed at [m] (the particle count follows from a packing of 0.58).
        radius_m: mean particle radius [m]; radius_spread: radii uniform in radius_m (1 +- spread).
        material, soil_soil, soil_body: particle material and contact pairs (see mulchwarp.soil).
        seed: random seed of the radii and the starting jitter.
        settle_time_s: most simulated time to settle [s]; settle_energy_ratio: settled when the mean
            kinetic energy per particle is below this times m g r (1e-4: a mean speed of ~1 mm/s for
            1.5 mm grains).
        count: particle count (0: from depth_m).
    """

    length_m: float = 0.06
    width_m: float = 0.04
    depth_m: float = 0.02
    radius_m: float = 1.5e-3
    radius_spread: float = 0.1
    material: SoilMaterial = SoilMaterial()
    soil_soil: ContactPair = ContactPair(restitution=0.5, friction=0.5, rolling_friction=0.1)
    soil_body: ContactPair = ContactPair(restitution=0.5, friction=0.5, rolling_friction=0.1)
    seed: int = 0
    settle_time_s: float = 1.0
    settle_energy_ratio: float = 1e-4
    count: int = 0

    def __post_init__(self):
        for name in ("length_m", "width_m", "depth_m", "radius_m", "settle_time_s", "settle_energy_ratio"):
            require_finite_positive(name, getattr(self, name), "m" if name.endswith("_m") else "")
        require_range("radius_spread", self.radius_spread, 0.0, 0.5, hi_open=True)
        if min(self.length_m, self.width_m) < 4.0 * self.radius_m:
            raise InputError(f"the box ({self.length_m:g} x {self.width_m:g} m) must be at least 4 radii ({4 * self.radius_m:g} m) wide")
        if int(self.count) < 0:
            raise InputError(f"count must be >= 0 (0: from depth_m), got {self.count}")

    def particle_count(self) -> int:
        if self.count:
            return int(self.count)
        mean_volume = 4.0 / 3.0 * math.pi * self.radius_m**3 * (1.0 + self.radius_spread**2)  # E[r^3] for uniform radii
        return max(1, int(round(0.58 * self.length_m * self.width_m * self.depth_m / mean_volume)))


def box_walls(builder, length_m: float, width_m: float, friction: float = 0.5, sides=("x0", "x1", "y0", "y1")) -> None:
    """Add the floor z = 0 and the walls of the box [0, L] x [0, W] to a ModelBuilder, as planes."""
    from .bodies import plane

    builder.add_ground(0.0, friction=friction, name="floor")
    walls = {"x0": ((0, 0, 0), (1, 0, 0)), "x1": ((length_m, 0, 0), (-1, 0, 0)), "y0": ((0, 0, 0), (0, 1, 0)),
             "y1": ((0, width_m, 0), (0, -1, 0))}  # fmt: skip
    for name in sides:
        point, normal = walls[name]
        builder.add_body(f"wall_{name}", plane(point, normal), friction=friction)


def starting_cloud(spec: BedSpec, count: int | None = None, z0_m: float = 0.0, rng=None) -> tuple:
    """(positions, radii) of ``count`` particles on a jittered lattice filling the box upwards from z0_m."""
    rng = rng if rng is not None else np.random.default_rng(spec.seed)
    n = spec.particle_count() if count is None else int(count)
    r_max = spec.radius_m * (1.0 + spec.radius_spread)
    a = 2.3 * r_max
    nx, ny = max(1, int((spec.length_m - 2 * r_max) // a) + 1), max(1, int((spec.width_m - 2 * r_max) // a) + 1)
    nz = int(math.ceil(n / (nx * ny)))
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    order = np.argsort(k.ravel(), kind="stable")  # fill from the bottom up
    grid = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)[order][:n].astype(float)
    span_x = (nx - 1) * a
    span_y = (ny - 1) * a
    pos = np.empty((n, 3))
    pos[:, 0] = 0.5 * (spec.length_m - span_x) + grid[:, 0] * a
    pos[:, 1] = 0.5 * (spec.width_m - span_y) + grid[:, 1] * a
    pos[:, 2] = z0_m + r_max + grid[:, 2] * a
    jitter = 0.1 * (a - 2 * r_max)
    pos += rng.uniform(-jitter, jitter, pos.shape)
    radii = spec.radius_m * rng.uniform(1.0 - spec.radius_spread, 1.0 + spec.radius_spread, n)
    return pos, radii


def lay_film(sheet, positions_m: np.ndarray, radii_m: np.ndarray, origin_xy_m=(0.0, 0.0), gap_m: float = 0.2e-3,
             margin_m: float | None = None):  # fmt: skip
    """``sheet`` (a flat film in z = 0) moved by ``origin_xy_m`` [m] to lie on the soil: its plane ``gap_m`` above
    the highest grain top under its footprint (the footprint grown by ``margin_m``, default the largest radius).

    Returns a new :class:`mulchwarp.film.Film`; no node starts inside a grain. Under gravity the film
    then falls onto the grains and drapes over them (a 12 mm film on 3 mm grains sinks about 2 mm
    between the highest ones). With no grain under the footprint it lies ``gap_m`` above the
    highest grain of the bed.
    """
    from .film import Film

    if sheet.node_count == 0:
        raise InputError("lay_film: the sheet has no nodes")
    if positions_m.shape[0] != radii_m.shape[0] or positions_m.shape[0] == 0:
        raise InputError(f"lay_film needs one radius per particle and at least one particle, got {positions_m.shape[0]} "
                         f"positions and {radii_m.shape[0]} radii")  # fmt: skip
    require_range("gap_m", gap_m, 0.0, math.inf)
    flat = float(np.ptp(sheet.node_pos_m[:, 2]))
    if flat > 1e-9:
        raise InputError(f"lay_film: the sheet must be flat (z = const), its heights span {flat:g} m")
    margin = float(radii_m.max()) if margin_m is None else float(margin_m)
    x0, y0 = float(origin_xy_m[0]), float(origin_xy_m[1])
    lo = sheet.node_pos_m[:, :2].min(axis=0) + (x0, y0) - margin
    hi = sheet.node_pos_m[:, :2].max(axis=0) + (x0, y0) + margin
    under = (positions_m[:, 0] > lo[0]) & (positions_m[:, 0] < hi[0]) & (positions_m[:, 1] > lo[1]) & (positions_m[:, 1] < hi[1])
    top = positions_m[:, 2] + radii_m
    z = float(top[under].max() if under.any() else top.max()) + gap_m
    shift = np.array([x0, y0, z - float(sheet.node_pos_m[0, 2])])
    return Film(sheet.node_pos_m + shift, sheet.facet_nodes, sheet.bond_nodes, sheet.facet_bonds, sheet.topology, sheet.spacing_m)


def cover_cloud(spec: "BedSpec", origin_xy_m, size_xy_m, depth_m: float, z0_m: float, seed: int | None = None) -> tuple:
    """(positions, radii) of the particles that settle to about ``depth_m`` [m] over a rectangle.

    The rectangle starts at ``origin_xy_m`` and measures ``size_xy_m`` (length along x, width
    along y) [m]. A loose cloud (as :func:`starting_cloud`) of ``spec``'s radii above height
    ``z0_m``, to rain over a film laid with :func:`lay_film` and settle: the cover of a buried
    film, or the soil of a furrow.
    """
    length, width = float(size_xy_m[0]), float(size_xy_m[1])
    require_finite_positive("size_xy_m", min(length, width), "m")
    require_finite_positive("depth_m", depth_m, "m")
    seed = spec.seed if seed is None else int(seed)
    sub = dataclasses.replace(spec, length_m=length, width_m=width, depth_m=depth_m, seed=seed, count=0)
    pos, radii = starting_cloud(sub, z0_m=z0_m, rng=np.random.default_rng(seed))
    return pos + np.array([float(origin_xy_m[0]), float(origin_xy_m[1]), 0.0]), radii


@dataclasses.dataclass(frozen=True, eq=False)
class SoilBed:
    """A settled bed: particle positions and radii [m], the box, the spec and the measured packing."""

    positions_m: np.ndarray
    radii_m: np.ndarray
    spec: BedSpec
    stats: dict

    def soil(self, **overrides) -> Soil:
        """The bed as a :class:`mulchwarp.soil.Soil` at rest (``overrides``: other Soil fields, e.g. soil_film)."""
        kw = dict(material=self.spec.material, soil_soil=self.spec.soil_soil, soil_body=self.spec.soil_body)
        kw.update(overrides)
        return Soil(self.positions_m, self.radii_m, **kw)

    @property
    def surface_height_m(self) -> float:
        return float(self.stats["surface_height_m"])

    def save(self, path) -> Path:
        """Write the bed to ``path`` (.npz: arrays, and the spec and stats as JSON), atomically."""
        import io

        from .jsonio import atomic_write_bytes

        path = Path(path)
        buf = io.BytesIO()
        meta = {"spec": _spec_to_dict(self.spec), "stats": self.stats, "format": "mulchwarp soil bed 1"}
        np.savez(buf, positions_m=self.positions_m, radii_m=self.radii_m, meta=np.array(json.dumps(meta)))
        atomic_write_bytes(path, buf.getvalue())
        return path


def _spec_to_dict(spec: BedSpec) -> dict:
    return dataclasses.asdict(spec)


def _spec_from_dict(d: dict) -> BedSpec:
    d = dict(d)
    d["material"] = SoilMaterial(**d["material"])
    d["soil_soil"] = ContactPair(**d["soil_soil"])
    d["soil_body"] = ContactPair(**d["soil_body"])
    return BedSpec(**d)


def load_bed(path) -> SoilBed:
    """Read a bed written by :meth:`SoilBed.save`."""
    from .jsonio import read_npz

    meta, arrays = read_npz(path, "soil bed file", "mulchwarp soil bed 1", "bed")
    from .scenecache import mark_used

    mark_used(path)  # a prepared bed in the cache folder: used now (mulchwarp cache --unused-days)
    try:
        pos, radii = arrays["positions_m"], arrays["radii_m"]
    except KeyError as exc:
        raise InputError(f"soil bed file {path}: not a mulchwarp bed (KeyError: {exc})") from None
    return SoilBed(pos, radii, _spec_from_dict(meta["spec"]), meta["stats"])


def surface_height(positions_m: np.ndarray, radii_m: np.ndarray, length_m: float, width_m: float) -> float:
    """Mean height of the bed's top [m]: over columns two mean diameters wide, the highest particle top, averaged."""
    cell = 4.0 * float(np.mean(radii_m))
    ix = np.clip((positions_m[:, 0] / cell).astype(int), 0, max(0, int(length_m / cell) - 1))
    iy = np.clip((positions_m[:, 1] / cell).astype(int), 0, max(0, int(width_m / cell) - 1))
    key = ix * 100000 + iy
    top = {}
    for k, z in zip(key, positions_m[:, 2] + radii_m):
        top[k] = max(top.get(k, -np.inf), z)
    return float(np.mean(list(top.values())))


def porosity(positions_m: np.ndarray, radii_m: np.ndarray, lo, hi, samples: int = 200_000, seed: int = 0) -> float:
    """Volume fraction of the box [lo, hi] outside every sphere (Monte Carlo, ``samples`` points)."""
    from scipy.spatial import cKDTree

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if np.any(hi <= lo):
        raise InputError(f"the measuring box is empty: lo {lo.tolist()}, hi {hi.tolist()} (the bed is too small or too shallow)")
    pts = np.random.default_rng(seed).uniform(lo, hi, (samples, 3))
    tree = cKDTree(positions_m)
    k = min(8, len(positions_m))
    dist, idx = tree.query(pts, k=k)
    dist, idx = dist.reshape(samples, k), idx.reshape(samples, k)
    inside = (dist < radii_m[idx]).any(axis=1)
    return float(1.0 - inside.mean())


def measure_bed(positions_m: np.ndarray, radii_m: np.ndarray, spec: BedSpec) -> dict:
    """Surface height [m], porosity and bulk density [kg/m^3] of the bed's core (see the module doc)."""
    h = surface_height(positions_m, radii_m, spec.length_m, spec.width_m)
    margin = 2.0 * float(radii_m.max())
    lo = [margin, margin, margin]
    hi = [spec.length_m - margin, spec.width_m - margin, h - 1.5 * margin]
    core = hi[2] > lo[2] + margin
    if not core:  # a bed a few grains deep: measured over most of its depth (floor and surface layers included)
        lo[2], hi[2] = 0.1 * h, 0.9 * h
    phi = porosity(positions_m, radii_m, lo, hi)
    return {
        "particles": int(len(radii_m)),
        "surface_height_m": h,
        "porosity": phi,
        "solid_fraction": 1.0 - phi,
        "bulk_density_kg_m3": spec.material.density_kg_m3 * (1.0 - phi),
        "core_box_m": [list(lo), list(hi)],
        "measured_in_core": bool(core),
    }


def settle(model, solver, state, control, spec: BedSpec, progress=None, what: str = "settling") -> dict:
    """Step until the mean kinetic energy per particle is below spec.settle_energy_ratio m g r, or settle_time_s."""
    soil = model.soil
    dt = 0.9 * model.stable_time_step()
    scale = float(np.mean(soil.mass_np) * GRAVITY_M_S2 * np.mean(soil.radius_np))
    chunk = max(1, int(round(0.005 / dt)))  # check every 5 ms of simulated time
    t0 = time.perf_counter()
    steps0 = state.step_count
    ratio = math.inf
    while state.time_s < spec.settle_time_s:
        solver.advance(state, control, dt, chunk)
        meas = solver.measure(state, control)
        ratio = meas.soil["kinetic_energy_J"] / soil.count / scale
        if progress is not None:
            progress(what, state.time_s, spec.settle_time_s, ratio)
        if ratio < spec.settle_energy_ratio and state.time_s > 0.02:
            break
    return {"settle_time_s": state.time_s, "settle_steps": state.step_count - steps0, "settle_wall_s": time.perf_counter() - t0,
            "kinetic_ratio": ratio, "settled": bool(ratio < spec.settle_energy_ratio), "dt_s": dt}  # fmt: skip


class PrepProgress:
    """A scene preparation's progress (settling a bed or a burial, relaxing a film), as lines through ``log``: one at
    most every ``every_s`` seconds of wall time, then :meth:`done`. It works as :func:`settle`'s ``progress``.

    ``every_s`` None: the log's ``progress_every_s`` where it has one (:func:`quiet_log`: none), else
    :attr:`EVERY_S`. A line gives the simulated time against its cap (the last chunk may pass it), the kinetic energy against the
    settled level (settling stops below it) and the wall time to the cap at the rate since the last line (a settling
    bed steps slower as its contacts grow): where it stops sooner, as it does once the energy is low, it ends sooner."""

    EVERY_S = 15.0

    def __init__(self, what: str, log=print, settled_ratio: float | None = None, every_s: float | None = None, clock=time.perf_counter):
        if every_s is None:  # a log may say how often it wants progress lines (math.inf: none; the CLI's --quiet)
            every_s = getattr(log, "progress_every_s", self.EVERY_S)
        self.what, self.log, self.settled_ratio, self.every_s, self.clock = what, log, settled_ratio, float(every_s), clock
        self.start = self.last = clock()
        self.last_t_s = 0.0

    def __call__(self, what: str, t_s: float, t_max_s: float, ratio: float) -> None:
        now = self.clock()
        if now - self.last < self.every_s or t_s <= self.last_t_s:
            return
        from .observers import duration_text

        left = max(0.0, t_max_s - t_s) * (now - self.last) / (t_s - self.last_t_s)
        self.last, self.last_t_s = now, t_s
        energy = f"kinetic energy {ratio / self.settled_ratio:.3g} x the settled level" if self.settled_ratio else f"kinetic energy / (m g r) {ratio:.3g}"
        rest = f"at this rate the cap comes in {duration_text(left)}" if t_s < t_max_s else "the cap is reached"
        self.log(f"{self.what}: {t_s * 1e3:.0f} ms simulated (cap {t_max_s * 1e3:.0f} ms) in {duration_text(now - self.start)}; {energy}; {rest}")

    def done(self, detail: str = "") -> None:
        """The closing line: the preparation's wall time (and ``detail``)."""
        from .observers import duration_text

        self.log(f"{self.what}: done in {duration_text(self.clock() - self.start)}" + (f" ({detail})" if detail else ""))


def quiet_log(line: str) -> None:
    """A build's log that prints its lines but wants no progress lines (:class:`PrepProgress`): the CLI's ``--quiet``."""
    print(line)


quiet_log.progress_every_s = math.inf


def settle_detail(info: dict) -> str:
    """What :func:`settle` did, for a closing line: the simulated time and whether it came to rest."""
    return f"{info['settle_time_s'] * 1e3:.0f} ms simulated, {'settled' if info['settled'] else 'not settled: the time cap came first'}"


def pour_bed(spec: BedSpec | None = None, device=None, progress=None, threads: int = 0) -> SoilBed:
    """Rain ``spec``'s particles into its box, settle them and measure the bed (see the module doc).

    ``threads``: the solver's (0: two for a bed of 2000 particles or more on a 2+ core CPU; the bed's bits
    are the same whatever it is)."""
    from .model import ModelBuilder
    from .solver import Solver

    spec = spec or BedSpec()
    pos, radii = starting_cloud(spec)
    soil = Soil(pos, radii, spec.material, soil_soil=spec.soil_soil, soil_body=spec.soil_body)
    builder = ModelBuilder(None)
    builder.add_soil(soil)
    box_walls(builder, spec.length_m, spec.width_m, friction=spec.soil_body.friction)
    model = builder.finalize(device)
    solver = Solver(model, gravity_m_s2=(0.0, 0.0, -GRAVITY_M_S2), threads=threads)
    state, control = model.state(), model.control()
    info = settle(model, solver, state, control, spec, progress)
    x = state.soil_pos.numpy()
    inside = (x[:, 0] > 0) & (x[:, 0] < spec.length_m) & (x[:, 1] > 0) & (x[:, 1] < spec.width_m) & (x[:, 2] > 0)
    if not inside.all():
        raise RuntimeError(f"{int((~inside).sum())} particles left the box while settling (time step too long?)")
    stats = measure_bed(x, radii, spec)
    stats.update(info)
    stats["max_overlap_ratio"] = float(solver.measure(state, control).soil["max_pair_overlap_ratio"])
    return SoilBed(x, radii, spec, stats)


def pour_bed_saying(spec: BedSpec, what: str, log=print, device=None, threads: int = 0) -> SoilBed:
    """:func:`pour_bed` with its progress said through ``log`` (:class:`PrepProgress`: a line every 15 s of wall time,
    and the closing one), as the protocols pour their beds."""
    progress = PrepProgress(what, log, spec.settle_energy_ratio)
    bed = pour_bed(spec, device=device, progress=progress, threads=threads)
    progress.done(settle_detail(bed.stats))
    return bed


# -- prepared scenes (a bed with a film or a tube in it, settled once and cached) -------------------------


def scene_key(cfg, skip: set) -> str:
    """A hash of ``cfg``'s fields (but ``skip``) and of :func:`mulchwarp.resume.code_fingerprint`: the whole source of
    mulchwarp and its kernels, the packages whose versions a run's bits follow, and the CPU. A prepared scene is made
    by the step, its force terms, the materials' derived constants and the checkpoint format as much as by the soil
    code; a key over the soil and contact files alone let a scene prepared before a change to any of the others be
    loaded after it (a cache that persists across versions then gives other bits than a fresh one)."""
    import hashlib

    from . import __version__
    from .resume import code_fingerprint

    data = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name not in skip}
    return hashlib.sha256(json.dumps({"v": __version__, "code": code_fingerprint(), "cfg": data}, sort_keys=True, default=str).encode()).hexdigest()[:20]


def reset_clock(state) -> None:
    """Set a prepared state's clock and step count to 0 and clear its impulse sums (a run starts from it)."""
    state.sim_time.zero_()
    state.sim_step.zero_()
    for attr in ("_soil_measured_at_s", "_contact_measured_at_s"):
        if hasattr(state, attr):
            delattr(state, attr)
    for name in ("soil_body_impulse", "soil_body_angular_impulse", "body_impulse_sum", "body_angular_impulse_sum"):
        if hasattr(state, name):
            getattr(state, name).zero_()


def load_prepared(path, model):
    """(state, control, info) of a cached prepared scene, or None if there is none or it does not fit the model."""
    from .checkpoint import load_checkpoint_with_metadata

    from .scenecache import mark_used

    path = Path(path)
    if not path.exists():
        return None
    try:
        kept = load_checkpoint_with_metadata(path, model)
    except InputError:
        return None  # a stale or foreign file: prepare again
    mark_used(path)  # used now (mulchwarp cache --unused-days)
    return kept


@contextlib.contextmanager
def preparing(solver, damping: float, soil_damping: float):
    """The solver as a scene's preparation steps it (settling, relaxing; the state kept for reruns): Cundall
    ``damping`` on the film and ``soil_damping`` on the soil, and the film in one step per step of the soil whatever
    its ``film_substeps`` (a kept state does not depend on the setting, and the cache keys leave it out); the run's
    settings are given back after."""
    saved = solver.damping, solver.soil.damping, solver.film_substeps
    solver.set_damping(damping, soil_damping)
    solver.film_substeps = 1
    try:
        yield solver
    finally:
        solver.set_damping(saved[0], saved[1])
        solver.film_substeps = saved[2]


def settle_and_keep(path, model, solver, spec: BedSpec, what: str, log=print, measure: bool = True) -> tuple:
    """Settle a fresh state of ``model`` (:func:`preparing`: damping 0.3 on film and soil, one film step per step of
    the soil, so runs that differ only in ``film_substeps`` start from the same bits), measure the bed, reset the
    clock and keep it at ``path``; returns (state, control, info)."""
    from .checkpoint import save_checkpoint

    state, control = model.state(), model.control()
    log(f"{what} ({model.soil.count} particles, {model.node_count} nodes); the prepared scene is kept for reruns in {path.parent}")
    progress = PrepProgress(what, log, spec.settle_energy_ratio)
    with preparing(solver, 0.3, 0.3):
        info = settle(model, solver, state, control, spec, progress=progress, what=what)
    progress.done(settle_detail(info))
    if measure:  # a bed in spec's box [0, L] x [0, W]
        x = state.soil_pos.numpy()
        free = ~model.soil.soil.fixed
        info.update(measure_bed(x[free], model.soil.radius_np[free], spec))
    reset_clock(state)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, state, control, metadata=info)
    return state, control, info
