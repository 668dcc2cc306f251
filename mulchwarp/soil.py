"""Soil: a granular DEM of spheres, coupled to the film and the rigid bodies in the same step.

Build::

    soil = Soil(positions_m, radii_m, SoilMaterial(), soil_soil=ContactPair(friction=0.5, rolling_friction=0.1))
    builder = ModelBuilder(film, FilmMaterial(), law)      # film=None: soil (and bodies) only
    builder.add_soil(soil)

The particles have their own State arrays (``soil_pos``, ``soil_vel``, ``soil_omega`` and
the contact histories) and are integrated in the same step as the film: the soil force
term (:class:`SoilForces`) computes every particle's contact force and torque and adds
the reactions to the film nodes it touches; its ``integrate`` stage moves the particles.
The contact law (Hertz-Mindlin with rolling resistance and linear cohesion) is described
in :mod:`mulchwarp.kernels.soil`; each pair of materials (soil-soil, soil-body, soil-film)
has its own :class:`ContactPair`.

Stable step: the soil's is a fraction (0.2, EDEM's usual choice) of the Rayleigh time
``pi r sqrt(rho / G) / (0.1631 nu + 0.8766)`` of the smallest particle; a film node a
particle presses on also gets the contact's stiffness at an overlap of ``film_overlap_ref``
(1 %) of the particle's radius (:meth:`Soil.film_contact_stiffness`), which the model's
stable step accounts for.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math

import numpy as np
import warp as wp

from mulchwarp import kernels

from .errors import InputError, require_finite_positive, require_range
from .fpmode import libm_each


def cube_m3(radii_m: np.ndarray) -> np.ndarray:
    """``radii_m ** 3`` by the C library's ``pow`` per radius (:func:`mulchwarp.fpmode.libm_each`): NumPy's array
    ``power`` differs in the last bit on AVX-512 for about a third of the radii, and a particle's mass is made of it."""
    return libm_each(lambda r: math.pow(r, 3.0), radii_m)


@dataclasses.dataclass(frozen=True)
class SoilMaterial:
    """Bulk properties of the soil's particles (SI).

    Attributes:
        density_kg_m3: particle (solid) density [kg/m^3] (mineral soil ~2650).
        youngs_modulus_Pa: particle Young's modulus [Pa]; agricultural DEM uses reduced values
            (1e6-1e8) for a longer step; 1e7 by default.
        poisson_ratio: particle Poisson ratio in [0, 0.5).
    """

    density_kg_m3: float = 2650.0
    youngs_modulus_Pa: float = 1e7
    poisson_ratio: float = 0.3

    def __post_init__(self):
        require_finite_positive("density_kg_m3", self.density_kg_m3, "kg/m^3")
        require_finite_positive("youngs_modulus_Pa", self.youngs_modulus_Pa, "Pa")
        require_range("poisson_ratio", self.poisson_ratio, 0.0, 0.5, hi_open=True)

    @property
    def shear_modulus_Pa(self) -> float:
        return self.youngs_modulus_Pa / (2.0 * (1.0 + self.poisson_ratio))


@dataclasses.dataclass(frozen=True)
class ElasticSolid:
    """Young's modulus [Pa] and Poisson ratio of a contact partner (a body, the film)."""

    youngs_modulus_Pa: float
    poisson_ratio: float

    def __post_init__(self):
        require_finite_positive("youngs_modulus_Pa", self.youngs_modulus_Pa, "Pa")
        require_range("poisson_ratio", self.poisson_ratio, 0.0, 0.5, hi_open=True)


STEEL = ElasticSolid(2.0e11, 0.3)


@dataclasses.dataclass(frozen=True)
class ContactPair:
    """Interaction parameters of soil with one material (soil, a body, the film).

    Attributes:
        restitution: normal coefficient of restitution in (0, 1] (1: elastic).
        friction: Coulomb sliding friction mu >= 0.
        rolling_friction: rolling resistance mu_r >= 0 (the rolling torque is at most mu_r R* F_n).
        cohesion_J_m3: linear cohesion energy density k_c >= 0 [J/m^3] (attraction k_c pi R* overlap).
        stiffness_scale: multiplies the pair's E* and G* (1 to 1000; default 1). Soil DEM runs on a
            reduced Young's modulus so that its step is long; against a tool that pushes grains at
            machine speed that soft contact lets them sink a tenth of a radius into the steel. A
            stiffer soil-tool pair (e.g. 10) keeps them out at no cost in step, because the step is
            set by the light film nodes and the soil-soil contacts, and the soil's step check
            (:meth:`Soil.stable_time_step`) counts it. The restitution stays exact (its damping is
            dimensionless).
    """

    restitution: float = 0.5
    friction: float = 0.5
    rolling_friction: float = 0.0
    cohesion_J_m3: float = 0.0
    stiffness_scale: float = 1.0

    def __post_init__(self):
        require_range("restitution", self.restitution, 0.0, 1.0, lo_open=True)
        require_range("friction", self.friction, 0.0, 100.0)
        require_range("rolling_friction", self.rolling_friction, 0.0, 10.0)
        require_range("cohesion_J_m3", self.cohesion_J_m3, 0.0, 1e12, "J/m^3")
        require_range("stiffness_scale", self.stiffness_scale, 1.0, 1000.0)


@functools.lru_cache(maxsize=64)
def damping_from_restitution(restitution: float) -> float:
    """The viscous coefficient gamma of :func:`mulchwarp.kernels.soil.hertz_mindlin` that gives ``restitution``.

    The normal contact, ``m x'' = -k x^1.5 - gamma sqrt(m S_n) x'`` with ``S_n = 1.5 k x^0.5``,
    scaled by ``x0 = (m v^2 / k)^0.4`` and ``t0 = x0 / v``, becomes
    ``x'' = -x^1.5 - gamma sqrt(1.5) x^0.25 x'`` (force never negative), the same for every impact
    speed: its restitution depends on gamma alone, which is found here by bisection
    (EDEM's closed form ``2 sqrt(5/6) |ln e| / sqrt(ln^2 e + pi^2)`` misses it by up to ~10 %).
    """
    e = float(restitution)
    if e >= 1.0:
        return 0.0
    # the solve takes ~1.6 s: its result is kept in the cache folder, keyed by e and by the solving code (same bits)
    from .jsonio import write_json_atomic
    from .scenecache import DAMPING_FILE, cache_dir

    path = cache_dir() / DAMPING_FILE
    code = _damping_code_hash()
    if code is None:  # no source to key the cache by (a frozen install): solve every time
        return _solve_damping(e)
    try:
        table = json.loads(path.read_text())
    except (OSError, ValueError):
        table = None
    if not (isinstance(table, dict) and table.get("code") == code and isinstance(table.get("gamma"), dict)):
        table = {"code": code, "gamma": {}}  # none yet, broken, or from other solving code
    if isinstance(table["gamma"].get(repr(e)), float):
        return table["gamma"][repr(e)]
    gamma = _solve_damping(e)
    table["gamma"][repr(e)] = gamma
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, table)
    except OSError:  # a read-only cache folder costs the solve again next time, nothing else
        pass
    return gamma


def _solve_damping(e: float) -> float:
    from scipy.optimize import brentq

    return float(brentq(lambda g: _restitution_of(g) - e, 0.0, 50.0, xtol=1e-12, rtol=1e-12))


@functools.lru_cache(maxsize=1)
def _damping_code_hash() -> str | None:
    """A hash of the solving code (the cache key besides e), or None where its source cannot be read."""
    import hashlib
    import inspect

    try:
        source = inspect.getsource(_solve_damping) + inspect.getsource(_restitution_of)
    except (OSError, TypeError):  # pragma: no cover - no source files
        return None
    return hashlib.sha256(source.encode()).hexdigest()[:16]


def _restitution_of(gamma: float) -> float:
    from scipy.integrate import solve_ivp

    c = gamma * math.sqrt(1.5)

    def rhs(_t, y):
        x, v = y
        xp = max(x, 0.0)
        return (v, -max(xp**1.5 + c * xp**0.25 * v, 0.0))

    def out(_t, y):
        return y[0]

    out.terminal, out.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 100.0), (0.0, 1.0), events=out, rtol=1e-11, atol=1e-13, first_step=1e-6, max_step=0.01)
    if not sol.t_events[0].size:
        return 0.0
    return float(-sol.y_events[0][0][1])


def hertz_contact_time_s(m_eff_kg: float, r_eff_m: float, e_star_Pa: float, impact_speed_m_s: float) -> float:
    """Duration of an undamped Hertz impact: 2.868 (m*^2 / (R* E*^2 v))^(1/5) [s]."""
    return 2.868 * (m_eff_kg**2 / (r_eff_m * e_star_Pa**2 * impact_speed_m_s)) ** 0.2


@dataclasses.dataclass(frozen=True, eq=False)
class Soil:
    """The particles of a soil and their contact parameters.

    Attributes:
        positions_m: (P, 3) initial centres [m].
        radii_m: (P,) radii [m].
        material: the particles' :class:`SoilMaterial`.
        soil_soil, soil_body, soil_film: the :class:`ContactPair` of each pair of materials.
        body_solid: elastic constants of the bodies (steel by default).
        velocities_m_s: (P, 3) initial velocities [m/s] (default rest).
        fixed: (P,) bool: particles that never move (a rough floor), default none.
        film_overlap_ref: overlap / radius at which the soil-film contact stiffness enters the stable step.
        rayleigh_fraction: the soil's step as a fraction of the Rayleigh time.
    """

    positions_m: np.ndarray
    radii_m: np.ndarray
    material: SoilMaterial = SoilMaterial()
    soil_soil: ContactPair = ContactPair()
    soil_body: ContactPair = ContactPair()
    soil_film: ContactPair = ContactPair(friction=0.4, restitution=0.3)
    body_solid: ElasticSolid = STEEL
    velocities_m_s: np.ndarray | None = None
    fixed: np.ndarray | None = None
    film_overlap_ref: float = 0.01
    rayleigh_fraction: float = 0.2

    def __post_init__(self):
        pos = np.ascontiguousarray(self.positions_m, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
            raise InputError(f"soil positions_m must have shape (P, 3) with P >= 1, got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise InputError("soil positions_m must be finite")
        r = np.broadcast_to(np.asarray(self.radii_m, dtype=np.float64), (pos.shape[0],)).copy()
        if not np.all(np.isfinite(r)) or not np.all(r > 0):
            raise InputError("soil radii_m must be finite and > 0 [m]")
        object.__setattr__(self, "positions_m", pos)
        object.__setattr__(self, "radii_m", r)
        v = np.zeros_like(pos) if self.velocities_m_s is None else np.ascontiguousarray(self.velocities_m_s, dtype=np.float64)
        if v.shape != pos.shape or not np.all(np.isfinite(v)):
            raise InputError(f"soil velocities_m_s must be finite with shape {pos.shape}")
        object.__setattr__(self, "velocities_m_s", v)
        fixed = np.zeros(pos.shape[0], dtype=bool) if self.fixed is None else np.asarray(self.fixed, dtype=bool).reshape(-1)
        if fixed.shape != (pos.shape[0],):
            raise InputError(f"soil fixed must be ({pos.shape[0]},) booleans")
        object.__setattr__(self, "fixed", fixed)
        for name in ("material",):
            if not isinstance(getattr(self, name), SoilMaterial):
                raise InputError(f"soil {name} must be a SoilMaterial")
        for name in ("soil_soil", "soil_body", "soil_film"):
            if not isinstance(getattr(self, name), ContactPair):
                raise InputError(f"soil {name} must be a ContactPair")
        require_range("film_overlap_ref", self.film_overlap_ref, 0.0, 1.0, lo_open=True)
        require_range("rayleigh_fraction", self.rayleigh_fraction, 0.0, 1.0, lo_open=True)

    @property
    def count(self) -> int:
        return int(self.positions_m.shape[0])

    @property
    def mass_kg(self) -> np.ndarray:
        """Each sphere's mass [kg]. The cube is the C library's ``pow`` per radius (:func:`cube_m3`), not NumPy's."""
        return self.material.density_kg_m3 * (4.0 / 3.0) * math.pi * cube_m3(self.radii_m)

    def rayleigh_time_s(self) -> float:
        """Rayleigh time of the smallest particle [s]."""
        m = self.material
        return math.pi * float(self.radii_m.min()) * math.sqrt(m.density_kg_m3 / m.shear_modulus_Pa) / (0.1631 * m.poisson_ratio + 0.8766)

    def stable_time_step(self) -> float:
        """The soil's step [s]: ``rayleigh_fraction`` of the Rayleigh time, shortened by sqrt(stiffness_scale) of the stiffest pair."""
        scale = max(p.stiffness_scale for p in (self.soil_soil, self.soil_body, self.soil_film))
        return self.rayleigh_fraction * self.rayleigh_time_s() / math.sqrt(scale)

    def film_contact_stiffness(self, film_solid: ElasticSolid) -> float:
        """Normal plus tangential stiffness [N/m] of a soil-film contact at ``film_overlap_ref`` of the largest radius."""
        e_star, g_star = effective_moduli(self.material, film_solid)
        e_star, g_star = e_star * self.soil_film.stiffness_scale, g_star * self.soil_film.stiffness_scale
        r = float(self.radii_m.max())
        sq = math.sqrt(r * self.film_overlap_ref * r)
        return 2.0 * e_star * sq + 8.0 * g_star * sq


def effective_moduli(soil: SoilMaterial, other) -> tuple:
    """(E*, G*) [Pa] of a soil particle against ``other`` (a SoilMaterial or an ElasticSolid)."""
    e1, n1 = soil.youngs_modulus_Pa, soil.poisson_ratio
    e2, n2 = other.youngs_modulus_Pa, other.poisson_ratio
    e_star = 1.0 / ((1.0 - n1 * n1) / e1 + (1.0 - n2 * n2) / e2)
    g_star = 1.0 / (2.0 * (2.0 - n1) * (1.0 + n1) / e1 + 2.0 * (2.0 - n2) * (1.0 + n2) / e2)
    return e_star, g_star


def _pair_struct(soil: SoilMaterial, other, pair: ContactPair) -> kernels.soil.ContactPair:
    e_star, g_star = effective_moduli(soil, other)
    return kernels.soil.contact_pair(e_star * pair.stiffness_scale, g_star * pair.stiffness_scale, damping_from_restitution(pair.restitution),
                                     pair.friction, pair.rolling_friction, pair.cohesion_J_m3)  # fmt: skip


class SoilModel:
    """The soil of a Model on a device (static arrays and the pair parameters)."""

    def __init__(self, soil: Soil, film_solid: ElasticSolid, device):
        self.soil = soil
        self.count = soil.count
        d = device
        self.radius_np = soil.radii_m
        self.mass_np = soil.mass_kg
        self.radius = wp.array(self.radius_np, dtype=wp.float64, device=d)
        self.mass = wp.array(self.mass_np, dtype=wp.float64, device=d)
        self.inv_mass = wp.array(1.0 / self.mass_np, dtype=wp.float64, device=d)
        self.fixed = wp.array(soil.fixed.astype(np.int32), dtype=wp.int32, device=d)
        self.free_count = int((~soil.fixed).sum())  # the particles that move (and evaluate their pairs)
        self.r_max_m = float(self.radius_np.max())
        self.r_min_m = float(self.radius_np.min())
        self.soil_soil = _pair_struct(soil.material, soil.material, soil.soil_soil)
        self.soil_body = _pair_struct(soil.material, soil.body_solid, soil.soil_body)
        self.soil_film = _pair_struct(soil.material, film_solid, soil.soil_film)
        self.film_solid = film_solid

    def initial_state(self, model) -> dict:
        d = model.device
        p = self.count
        nb = model.bodies.count if model.bodies is not None else 0
        slots = 16
        return {
            "soil_pos": wp.array(self.soil.positions_m, dtype=wp.vec3d, device=d),
            "soil_vel": wp.array(self.soil.velocities_m_s, dtype=wp.vec3d, device=d),
            "soil_omega": wp.zeros(p, dtype=wp.vec3d, device=d),
            "soil_force": wp.zeros(p, dtype=wp.vec3d, device=d),
            "soil_torque": wp.zeros(p, dtype=wp.vec3d, device=d),
            # the Verlet list and its contact histories (slots per particle; -1 ends a list)
            "soil_nbr": wp.full(p * slots, -1, dtype=wp.int32, device=d),
            "soil_hist_t": wp.zeros(p * slots, dtype=wp.vec3d, device=d),
            "soil_hist_r": wp.zeros(p * slots, dtype=wp.vec3d, device=d),
            "soil_body_hist_t": wp.zeros((p, max(nb, 1)), dtype=wp.vec3d, device=d),
            "soil_body_hist_r": wp.zeros((p, max(nb, 1)), dtype=wp.vec3d, device=d),
            "soil_film_cand": wp.full(p * 8, -1, dtype=wp.int32, device=d),
            "soil_film_hist_t": wp.zeros(p, dtype=wp.vec3d, device=d),
            "soil_film_hist_r": wp.zeros(p, dtype=wp.vec3d, device=d),
            # where particles and film nodes were when the lists were built, and the skin then [m] (-1: never)
            "soil_build_pos": wp.array(self.soil.positions_m, dtype=wp.vec3d, device=d),
            "soil_build_node_pos": wp.clone(model.node_rest_pos),
            "soil_skin": wp.array([-1.0], dtype=wp.float64, device=d),
            # reactions on each body since the last measure [N s], [N m s]
            "soil_body_impulse": wp.zeros(max(nb, 1), dtype=wp.vec3d, device=d),
            "soil_body_angular_impulse": wp.zeros(max(nb, 1), dtype=wp.vec3d, device=d),
            "soil_stats": wp.zeros(8, dtype=wp.float64, device=d),
        }


class SoilForces:
    """The soil's force term: particle contacts (with each other, the bodies and the film) and their integration.

    ``prepare`` (host, before a step or a captured chunk) rebuilds the Verlet lists when a particle
    or film node could have moved half the skin by the end of the chunk; ``eval`` computes the contact
    forces (and adds the film's share to ``node_force``); ``integrate`` moves the particles.
    """

    name = "soil"
    modules = (kernels.soil, kernels.contact)

    def __init__(self, model, gravity_m_s2=(0.0, 0.0, 0.0), skin_fraction: float = 0.25, damping: float = 0.0):
        if model.soil is None:
            raise InputError("the model has no soil (ModelBuilder.add_soil)")
        self.model = model
        self.soil = model.soil
        self.gravity = wp.vec3d(*np.asarray(gravity_m_s2, dtype=np.float64))
        self.damping = require_range("soil_damping", damping, 0.0, 1.0, hi_open=True)
        self.skin_min_m = float(skin_fraction) * self.soil.r_min_m
        self.skin_max_m = self.soil.r_min_m
        d = model.device
        self._grid = wp.HashGrid(64, 64, 64, device=d)
        self._points = wp.zeros(self.soil.count, dtype=wp.vec3, device=d)
        self._count = wp.zeros(self.soil.count, dtype=wp.int32, device=d)
        film = model.film
        self.has_film = model.node_count > 0
        if self.has_film:
            self._facets = wp.array(film.facet_nodes, dtype=wp.vec3i, device=d)
            self._facet_bonds = wp.array(film.facet_bonds, dtype=wp.vec3i, device=d)
            self._film_points = wp.array(film.node_pos_m.astype(np.float32), dtype=wp.vec3, device=d)
            self._film_mesh = wp.Mesh(points=self._film_points, indices=wp.array(film.facet_nodes.ravel(), dtype=wp.int32, device=d))
        else:
            self._facets = wp.zeros(0, dtype=wp.vec3i, device=d)
            self._facet_bonds = wp.zeros(0, dtype=wp.vec3i, device=d)
        self._no_bonds = wp.zeros(0, dtype=wp.int64, device=d)
        self._no_vec3 = wp.zeros(0, dtype=wp.vec3d, device=d)
        self._no_int = wp.zeros(0, dtype=wp.int32, device=d)
        self._node_radius = float(model.node_radius_m) if self.has_film else 0.0
        self._all_nodes = np.arange(model.node_count)
        self.graph_version = 0
        self.rebuilds = 0
        self._bodies_struct = None  # (state, control, their Bodies struct): made once, not at every step
        # each particle's share of its pairs' elastic energy [J] and its largest pair overlap / radius, this step
        self._pair_energy = wp.zeros(self.soil.count, dtype=wp.float64, device=d)
        self._pair_ratio = wp.zeros(self.soil.count, dtype=wp.float64, device=d)
        self.pairs_elsewhere = False  # True while a stepper captures the rest of a step (it launches the pairs itself)
        # the particles with at least one film candidate (the film sub-steps' contacts run over these only): capacity
        # grown by powers of two (growing re-captures graphs), the count, and the candidate array they were listed from
        self._film_list = wp.zeros(64, dtype=wp.int32, device=d)
        self._film_list_count = wp.zeros(1, dtype=wp.int32, device=d)
        self._film_list_of = None
        self._film_listed = None
        self.use_film_list = True  # False: every particle at every film sub-step (the same bits, slower; for the tests)
        self._film_buffers = None  # (sub-steps, force increments, torque increments, touching flags)
        # a particle is tested against a plane only while it can reach it within the chunk: per particle, one bit per
        # body (the first bodies.MASK_BITS; the others are always tested) that soil_forces tests. Made in prepare.
        from .bodies import MASK_BITS, PLANE, always_tested_bits

        bodies = model.bodies.bodies if model.bodies is not None else ()
        self._planes = [(k, np.asarray(b.shape.normal, dtype=np.float64)) for k, b in enumerate(bodies) if b.shape.kind == PLANE and k < MASK_BITS]
        self._always_tested_bits = always_tested_bits(bodies)
        self._body_mask = wp.full(max(self.soil.count, 1), -1, dtype=wp.int32, device=d)
        self._every_body = wp.full(max(self.soil.count, 1), -1, dtype=wp.int32, device=d)  # for a state not prepared here
        self._mask_of = None  # the state the mask was made for
        self.use_body_mask = True  # False: every particle against every body at every step (the same bits, slower; for the tests)

    # -- host-side preparation ---------------------------------------------------------------

    def prepare(self, state, control, horizon_s: float) -> float:
        """Rebuild the neighbour and film-candidate lists if they may not hold for ``horizon_s`` [s] from now;
        return the time [s] the lists are good for (the solver steps no further before calling again).

        A pair not listed was farther apart than the skin when the lists were built: it can touch
        only after the two moved a skin between them. Each particle's travel is bounded by twice
        its fastest speed (or the fastest body's) times the time; film nodes likewise. The skin of a
        rebuild covers the horizon, at least ``skin_fraction`` and at most one smallest radius (then
        the solver takes shorter chunks).
        """
        x = state.soil_pos.numpy()
        v = state.soil_vel.numpy()
        drive = float(control.max_drive_speed_m_s) if control is not None else 0.0
        rate = 2.0 * (float(np.sqrt(np.max(np.einsum("ij,ij->i", v, v)))) + drive)  # bound on a particle's speed [m/s]
        dx = x - state.soil_build_pos.numpy()
        disp = float(np.sqrt(np.max(np.einsum("ij,ij->i", dx, dx))))
        film_disp = film_rate = 0.0
        if self.has_film:
            # only nodes of intact facets touch soil (torn facets are holes): a torn-off node flying fast does not shorten the lists
            live = self._live_nodes(state)
            dn = state.node_pos.numpy()[live] - state.soil_build_node_pos.numpy()[live]
            vn = state.node_vel.numpy()[live]
            if live.size:
                film_disp = float(np.sqrt(np.max(np.einsum("ij,ij->i", dn, dn))))
                film_rate = 2.0 * float(np.sqrt(np.max(np.einsum("ij,ij->i", vn, vn))))
        skin = float(state.soil_skin.numpy()[0])

        def good_for(skin_m, d_p, d_f):
            h = (0.5 * skin_m - d_p) / rate if rate > 0 else math.inf
            if self.has_film:
                h = min(h, (skin_m - d_p - d_f) / (rate + film_rate) if rate + film_rate > 0 else math.inf)
            return h

        if skin >= 0.0 and good_for(skin, disp, film_disp) >= horizon_s:
            if self.has_film and self._film_list_of is not state.soil_film_cand:  # a state not listed here (a loaded checkpoint)
                self._list_film_particles(state, state.soil_film_cand.numpy().reshape(self.soil.count, -1)[:, 0] >= 0)
            good = good_for(skin, disp, film_disp)
        else:
            need = max(2.0 * rate * horizon_s, (rate + film_rate) * horizon_s if self.has_film else 0.0)
            skin = min(max(self.skin_min_m, 1.25 * need), self.skin_max_m)
            self._rebuild(state, skin)
            good = max(good_for(skin, 0.0, 0.0), 0.0)
        chunk_s = min(horizon_s, good)
        self._mask_planes(state, control, x, chunk_s, rate * chunk_s + skin)
        return good

    def _mask_planes(self, state, control, x: np.ndarray, chunk_s: float, travel_m: float) -> None:
        """Each particle's bits of the planes it can reach within the next ``chunk_s`` [s]: its centre's height over
        the plane within its radius, ``travel_m`` (its travel bound over the chunk, as the Verlet lists', plus the
        skin) and the plane's own travel. A turning plane is always tested."""
        self._mask_of = state
        if not self._planes:
            return
        mask = np.full(self.soil.count, self._always_tested_bits, dtype=np.int64)
        if not self.use_body_mask:
            mask[:] = -1
        else:
            pivot, rot = state.body_pivot.numpy(), state.body_rotation.numpy()
            vel = control.body_velocity.numpy() if control is not None else np.zeros_like(pivot)
            omega = control.body_omega.numpy() if control is not None else np.zeros_like(pivot)
            radius = self.soil.radius_np
            for k, normal0 in self._planes:
                if np.linalg.norm(omega[k]) > 0.0:
                    mask |= 1 << k
                    continue
                height = (x - pivot[k]) @ (rot[k] @ normal0)
                mask[height <= radius + travel_m + np.linalg.norm(vel[k]) * chunk_s] |= 1 << k
        self._body_mask.assign(mask.astype(np.int32))

    def _live_nodes(self, state) -> np.ndarray:
        """Indices of the film nodes on at least one intact facet (all three bonds intact), from the state's failure mask."""
        broken = state.bond_broken_step.numpy() >= 0
        if not broken.any():
            return self._all_nodes
        film = self.model.film
        intact = ~broken[film.facet_bonds].any(axis=1)
        return np.unique(film.facet_nodes[intact])

    def _rebuild(self, state, skin: float) -> None:
        model, soil = self.model, self.soil
        d = model.device
        p = soil.count
        wp.launch(kernels.soil.soil_points_f32, dim=p, inputs=[state.soil_pos], outputs=[self._points], device=d)
        self._grid.build(self._points, float(2.0 * soil.r_max_m + skin))
        old = (state.soil_nbr, state.soil_hist_t, state.soil_hist_r)
        old_slots = old[0].shape[0] // p
        slots = old_slots
        for _attempt in range(2):  # shrink the lists when they are mostly empty (at most one retry)
            while True:
                nbr = wp.empty(p * slots, dtype=wp.int32, device=d)
                ht = wp.empty(p * slots, dtype=wp.vec3d, device=d)
                hr = wp.empty(p * slots, dtype=wp.vec3d, device=d)
                wp.launch(kernels.soil.build_neighbours, dim=p,
                          inputs=[self._grid.id, self._points, state.soil_pos, soil.radius, soil.r_max_m, skin, slots, old_slots, *old],
                          outputs=[nbr, ht, hr, self._count], device=d)  # fmt: skip
                need = int(self._count.numpy().max())
                if need <= slots:
                    break
                slots = 1 << int(math.ceil(math.log2(need)))
            if slots <= 16 or 4 * need > slots:
                break
            slots = max(16, 1 << int(math.ceil(math.log2(max(need, 1)))))
        if slots == old_slots:
            for a, b in zip(old, (nbr, ht, hr)):
                wp.copy(a, b)
        else:
            state.soil_nbr, state.soil_hist_t, state.soil_hist_r = nbr, ht, hr
            self.graph_version += 1
        if self.has_film:
            wp.launch(kernels.contact.film_points_f32, dim=model.node_count, inputs=[state.node_pos], outputs=[self._film_points], device=d)
            self._film_mesh.refit()
            fslots = state.soil_film_cand.shape[0] // p
            while True:
                cand = wp.empty(p * fslots, dtype=wp.int32, device=d)
                wp.launch(kernels.soil.build_film_candidates, dim=p,
                          inputs=[self._film_mesh.id, self._facets, state.node_pos, self._node_radius, state.soil_pos, soil.radius, skin,
                                  fslots],
                          outputs=[cand, self._count], device=d)  # fmt: skip
                counts = self._count.numpy()  # each particle's film candidates (read once: the slots and the list)
                need = int(counts.max())
                if need <= fslots:
                    break
                fslots = 1 << int(math.ceil(math.log2(need)))
            if cand.shape[0] == state.soil_film_cand.shape[0]:
                wp.copy(state.soil_film_cand, cand)
            else:
                state.soil_film_cand = cand
                self.graph_version += 1
            self._list_film_particles(state, counts > 0)
            wp.copy(state.soil_build_node_pos, state.node_pos)
        wp.copy(state.soil_build_pos, state.soil_pos)
        state.soil_skin.assign(np.array([skin]))
        self.rebuilds += 1

    def _list_film_particles(self, state, has_candidates: np.ndarray) -> None:
        """List the particles with film candidates (``has_candidates``, per particle) for the film sub-steps' contacts.

        The others keep a zero film history without being visited: a particle touching the film at a rebuild's last
        sub-step has the facet it touched within its reach plus the skin now, so it is listed; one not touching had
        its history zeroed by that sub-step."""
        idx = np.flatnonzero(has_candidates).astype(np.int32)
        if len(idx) > self._film_list.shape[0]:
            self._film_list = wp.zeros(1 << int(math.ceil(math.log2(len(idx)))), dtype=wp.int32, device=self.model.device)
            self.graph_version += 1
            self._film_listed = None
        if self._film_listed is None or not np.array_equal(self._film_listed, idx):
            padded = np.zeros(self._film_list.shape[0], dtype=np.int32)
            padded[: len(idx)] = idx
            self._film_list.assign(padded)
            self._film_list_count.assign(np.array([len(idx)], dtype=np.int32))
            self._film_listed = idx
        self._film_list_of = state.soil_film_cand

    # -- the step ------------------------------------------------------------------------------

    def _bodies_for(self, state, control) -> kernels.soil.Bodies:
        """The Bodies struct of ``state`` and ``control`` (their arrays never change: kept while they are the same objects)."""
        kept = self._bodies_struct
        if kept is None or kept[0] is not state or kept[1] is not control:
            kept = self._bodies_struct = (state, control, self._bodies(state, control))
        return kept[2]

    def _bodies(self, state, control) -> kernels.soil.Bodies:
        model = self.model
        b = kernels.soil.Bodies()
        bs = model.bodies
        if bs is None:
            d = model.device
            b.count = 0
            z = wp.zeros(1, dtype=wp.vec3d, device=d)
            b.kind = wp.zeros(1, dtype=wp.int32, device=d)
            b.watertight_reach = b.sphere_radius = b.bound_radius = wp.zeros(1, dtype=wp.float64, device=d)
            b.half_extent = wp.zeros(1, dtype=wp.vec3d, device=d)
            b.mesh = wp.zeros(1, dtype=wp.uint64, device=d)
            b.plane_normal = b.pivot0 = b.center0 = b.velocity = b.omega = b.pivot = b.pivot_prev = z
            b.rotation = b.rotation_prev = wp.zeros(1, dtype=wp.mat33d, device=d)
            return b
        b.count = bs.count
        b.kind, b.watertight_reach, b.mesh, b.plane_normal = bs.kind, bs.watertight_reach, bs.mesh, bs.plane_normal
        b.sphere_radius, b.pivot0, b.center0, b.bound_radius = bs.sphere_radius, bs.pivot0, bs.center0, bs.bound_radius
        b.half_extent = bs.half_extent
        b.velocity, b.omega = control.body_velocity, control.body_omega
        b.pivot, b.rotation, b.pivot_prev, b.rotation_prev = state.body_pivot, state.body_rotation, state.body_pivot_prev, state.body_rotation_prev
        return b

    def eval(self, model, state_in, state_out, control, contacts, node_force, energy, mode: int, dt_s: float) -> None:
        if not self.pairs_elsewhere:
            self.eval_pairs(state_in, state_out, mode, dt_s, 0, self.soil.count)
        self.eval_rest(model, state_in, state_out, control, node_force, mode, dt_s)

    def eval_pairs(self, state_in, state_out, mode: int, dt_s: float, first: int, count: int) -> None:
        """The particle-particle contacts of particles ``first`` .. ``first + count - 1`` (writes only theirs)."""
        soil = self.soil
        p = soil.count
        wp.launch(
            kernels.soil.soil_pair_forces,
            dim=int(count),
            inputs=[int(first), int(mode), float(dt_s), soil.radius, soil.mass, soil.fixed, state_in.soil_pos, state_in.soil_vel,
                    state_in.soil_omega, state_in.soil_nbr.shape[0] // p, state_in.soil_nbr, state_in.soil_hist_t, state_in.soil_hist_r,
                    soil.soil_soil],
            outputs=[state_in.soil_force, state_in.soil_torque, self._pair_energy, self._pair_ratio, state_out.soil_hist_t, state_out.soil_hist_r],
            device=self.model.device,
        )  # fmt: skip

    BODIES, FILM = 1, 2  # eval_rest's parts

    def film_buffers(self, substeps: int) -> tuple:
        """(force increments, torque increments, touching flags): a slot per film sub-step and particle, for the
        film's sub-steps run beside the pairs (:class:`mulchwarp.partition.SoilPairStepper`), whose increments are added
        after the bodies' contacts (:meth:`add_film_contacts`); made once per sub-step count."""
        kept = self._film_buffers
        if kept is None or kept[0] != substeps:
            n, d = substeps * self.soil.count, self.model.device
            kept = self._film_buffers = (substeps, wp.zeros(n, dtype=wp.vec3d, device=d), wp.zeros(n, dtype=wp.vec3d, device=d),
                                         wp.zeros(n, dtype=wp.int32, device=d))  # fmt: skip
            self.graph_version += 1
        return kept[1:]

    def _films_listed(self, state) -> bool:
        """Whether a film sub-step of ``state`` runs over the particles listed near the film (its list is this state's)."""
        return self.use_film_list and self._film_list_of is state.soil_film_cand

    def _over(self, listed: bool) -> tuple:
        """(launch dim, the kernels' first three arguments) of a launch over the listed particles or over all of them."""
        return (self._film_list.shape[0] if listed else self.soil.count), [int(listed), self._film_list, self._film_list_count]

    def add_film_contacts(self, state, substeps: int) -> None:
        """Add the film contacts kept in the :meth:`film_buffers` over ``substeps`` sub-steps to the particles' force and
        torque, after their pairs and bodies: the same sums, in the same order, as sub-steps adding their own."""
        dim, over = self._over(self._films_listed(state))
        wp.launch(kernels.soil.soil_add_film_contacts, dim=dim, inputs=[*over, int(substeps), *self.film_buffers(substeps)],
                  outputs=[state.soil_force, state.soil_torque], device=self.model.device)  # fmt: skip

    def eval_rest(self, model, state_in, state_out, control, node_force, mode: int, dt_s: float, parts: int = 3,
                  film_weight: float = 1.0, film_into: int = 0) -> None:
        """The contacts with the bodies and the film, after :meth:`eval_pairs` of every particle.

        ``parts``: :attr:`BODIES` | :attr:`FILM` (both: one step of everything); ``film_weight``: the share of the film
        contacts' reaction the particles take (1 / n for each of the film's n sub-steps of one particle step);
        ``film_into`` (the film alone, sub-step ``film_into`` of n, counted from 1): keep the particles' increments in
        the :meth:`film_buffers` instead of adding them, so that the pairs may run at the same time."""
        soil = self.soil
        p = soil.count
        fslots = state_in.soil_film_cand.shape[0] // p
        film = (self._facets, self._facet_bonds, state_in.bond_broken_step if self.has_film else self._no_bonds, state_in.node_pos,
                state_in.node_vel, model.node_mass, self._node_radius)  # fmt: skip
        out = state_out
        # the film alone (a film sub-step): only the particles listed with film candidates, where the list is this state's
        listed = parts == self.FILM and self._films_listed(state_in)
        if film_into:
            if parts != self.FILM:
                raise ValueError("film_into: the film's contacts alone (parts=FILM)")
            if self._film_buffers is None or film_into > self._film_buffers[0]:
                raise ValueError("film_into: film_buffers(n) with n >= film_into first")
            buffers = self._film_buffers[1:]
        else:
            buffers = (self._no_vec3, self._no_vec3, self._no_int)
        dim, over = self._over(listed)
        wp.launch(
            kernels.soil.soil_forces,
            dim=dim,
            inputs=[*over, int(mode), float(dt_s), int(parts), float(film_weight), soil.radius, soil.mass, state_in.soil_pos, state_in.soil_vel, state_in.soil_omega,
                    self._pair_energy, self._pair_ratio, self._bodies_for(state_in, control), soil.soil_body, state_in.soil_body_hist_t,
                    state_in.soil_body_hist_r, fslots, state_in.soil_film_cand, *film, soil.soil_film, state_in.soil_film_hist_t,
                    state_in.soil_film_hist_r, int(film_into), *buffers],
            outputs=[state_in.soil_force, state_in.soil_torque, out.soil_body_hist_t, out.soil_body_hist_r, out.soil_film_hist_t,
                     out.soil_film_hist_r, node_force, state_in.node_contact_mass,
                     out.soil_body_impulse, out.soil_body_angular_impulse, out.soil_stats,
                     self._body_mask if self._mask_of is state_in else self._every_body,
                     int(out.soil_body_hist_t is state_in.soil_body_hist_t)],
            device=model.device,
        )  # fmt: skip

    def integrate(self, model, state_in, state_out, control, dt_s: float) -> None:
        soil = self.soil
        wp.launch(
            kernels.soil.soil_integrate,
            dim=soil.count,
            inputs=[float(dt_s), self.gravity, float(self.damping), soil.radius, soil.inv_mass, soil.fixed, state_in.soil_force, state_in.soil_torque,
                    state_in.soil_pos, state_in.soil_vel, state_in.soil_omega, int(model.node_count == 0), state_in.sim_step,
                    state_in.sim_time],
            outputs=[state_out.soil_pos, state_out.soil_vel, state_out.soil_omega, state_out.sim_step, state_out.sim_time],
            device=model.device,
        )  # fmt: skip

    # -- observation ---------------------------------------------------------------------------

    def measure(self, state, control, elapsed_s: float) -> dict:
        """Kinetic and elastic energy [J], largest speed [m/s], the largest overlaps / radius since the last
        measure (against bodies, the film, other particles), the soil's force on the film now [N], and the
        soil's mean force [N] and torque [N m] on each body over ``elapsed_s``. Called by the solver's measure after its measure-mode ``eval``
        (which adds the elastic energy); resets the running maxima and the impulse sums."""
        model, soil = self.model, self.soil
        d = model.device
        scal = wp.zeros(3, dtype=wp.float64, device=d)
        wp.launch(kernels.soil.soil_measure, dim=soil.count, inputs=[soil.mass, soil.radius, state.soil_vel, state.soil_omega, state.soil_pos],
                  outputs=[scal], device=d)  # fmt: skip
        # stats: running maxima since the last measure; [3] the elastic energy the solver's measure-mode eval just added
        stats = state.soil_stats.numpy().copy()
        state.soil_stats.zero_()
        s = scal.numpy()
        names = model.body_names
        imp, ang = state.soil_body_impulse.numpy(), state.soil_body_angular_impulse.numpy()
        force = {n: (imp[k] / elapsed_s if elapsed_s > 0 else np.zeros(3)) for k, n in enumerate(names)}
        torque = {n: (ang[k] / elapsed_s if elapsed_s > 0 else np.zeros(3)) for k, n in enumerate(names)}
        if elapsed_s > 0:
            state.soil_body_impulse.zero_()
            state.soil_body_angular_impulse.zero_()
        return {
            "kinetic_energy_J": float(s[0]),
            "max_speed_m_s": float(s[1]),
            "nonfinite": int(s[2]),
            "elastic_energy_J": float(stats[3]),
            "max_body_overlap_ratio": float(stats[0]),
            "max_film_overlap_ratio": float(stats[1]),
            "max_pair_overlap_ratio": float(stats[2]),
            "film_force_N": stats[4:7].copy(),
            "film_normal_force_N": float(stats[7]),
            "body_force_N": force,
            "body_torque_N_m": torque,
        }
