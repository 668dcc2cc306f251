"""Model (static), State (per step) and Control (user-driven) of a film simulation.

Build a model with :class:`ModelBuilder`::

    film = rectangle_film(0.02, 0.06, 1e-3)
    builder = ModelBuilder(film, FilmMaterial(), ElasticBond(stiffness_N_m=43.3, break_force_N=0.1))
    builder.add_clamp("fixed", film.nodes_in_box(hi=(0, None, None)))
    builder.add_clamp("moving", film.nodes_in_box(lo=(0.06, None, None)))
    model = builder.finalize(device="cpu")
    state, control = model.state(), model.control()
    control.set_clamp_velocity("moving", (0.01, 0.0, 0.0))

All arrays are SI: positions [m], velocities [m/s], masses [kg], stiffness [N/m], forces [N].
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import warp as wp

from .laws import BOND_LAWS, BondArrays, BondLaw
from .modifiers import Anisotropy, StrengthScatter
from .errors import InputError, require_finite_positive
from .film import Film
from .material import FilmMaterial

log = logging.getLogger(__name__)

# Lanczos (scipy eigsh) for the largest eigenvalue of the stable-step bound: relative tolerance, and the factor the
# estimate is raised by (the Ritz value is a lower bound of lambda_max; see Model._stable_time_step_spectral)
LANCZOS_TOL = 1e-4
LANCZOS_MARGIN = 1e-4
LANCZOS_TIGHT_MAX_NODES = 20_000  # up to this many free nodes: tol 1e-9 from a constant start (fast there; the round-2 path)
# the eigenvalue is rounded up to this many significant bits before it sets the step: the solvers' last bits follow
# the CPU kernels OpenBLAS picks (up to ~30 ulps apart), and a coarse value gives every CPU the same step (docs/physics.md)
STEP_EIGENVALUE_BITS = 20

AXES = "xyz"


def round_up_bits(x: float, bits: int) -> float:
    """x > 0 rounded up to ``bits`` significant binary digits (exact: a power-of-two scale, a ceil and its inverse).

    The stable step's eigenvalue comes from LAPACK / ARPACK on OpenBLAS, whose kernels (chosen by the CPU) differ in the
    last bits (up to ~30 ulps seen, 7e-15 relative); rounded up to 20 bits (at most 1e-6 up, a step at most 5e-7 shorter)
    it is the same number on every CPU unless the exact value lies within those ulps of a 20-bit boundary (about 1 in 10^8).
    """
    m, e = math.frexp(x)  # x = m 2^e, 0.5 <= m < 1
    scale = float(1 << bits)
    return math.ldexp(math.ceil(m * scale) / scale, e)


def _axes_mask(axes: str) -> int:
    axes = axes.lower()
    if not axes or any(a not in AXES for a in axes):
        raise InputError(f"axes must be a non-empty combination of 'x', 'y', 'z', got {axes!r}")
    return sum(1 << AXES.index(a) for a in set(axes))


@dataclasses.dataclass(frozen=True)
class Clamp:
    """A named group of nodes whose ``axes_mask`` DOFs are driven (Control), 0 velocity by default."""

    name: str
    nodes: np.ndarray
    axes_mask: int


def resolve_device(device):
    """The Warp device for ``device`` (None: Warp's default), or InputError listing the available ones."""
    try:
        return wp.get_device(device)
    except Exception:  # noqa: BLE001 - Warp raises RuntimeError/ValueError for unknown devices
        names = [d.alias for d in wp.get_devices()]
        raise InputError(f"device {device!r} is not available here; available devices: {names}") from None


class ModelBuilder:
    """Collects a film, its material, its bond law, modifiers and clamps; ``finalize`` makes the Model."""

    def __init__(self, film: Film | None, material: FilmMaterial | None = None, bond_law=None, mass_scale: float = 1.0):
        if film is None:  # soil and bodies only
            film = Film.empty()
            if material is None:
                material = FilmMaterial()
            if bond_law is None:
                from .laws import ElasticBond

                bond_law = ElasticBond(stiffness_N_m=1.0)
        if not isinstance(film, Film):
            raise InputError(f"film must be a mulchwarp Film, got {type(film).__name__}")
        if not isinstance(material, FilmMaterial):
            raise InputError(f"material must be a FilmMaterial, got {type(material).__name__}")
        if not isinstance(bond_law, BondLaw):
            raise InputError(f"bond_law must be one of the registered laws {list(BOND_LAWS)}, got {type(bond_law).__name__}")
        self.film = film
        self.material = material
        self.bond_law = bond_law
        self.mass_scale = require_finite_positive("mass_scale", mass_scale)
        self.anisotropy: Anisotropy | None = None
        self.strength_scatter: StrengthScatter | None = None
        self.clamps: list[Clamp] = []
        self.bodies: list = []
        self.soil = None

    def add_clamp(self, name: str, nodes, axes: str = "xyz") -> None:
        """Lock ``axes`` of ``nodes``; they move at the clamp's prescribed velocity (Control), 0 by default."""
        raw = np.asarray(nodes)
        if raw.size and (raw.dtype == bool or not np.issubdtype(raw.dtype, np.integer)):
            raise InputError(f"clamp {name!r}: node indices must be integers (e.g. from film.nodes_in_box), got {raw.dtype} values")
        nodes = np.unique(raw.astype(np.int64).ravel())
        if nodes.size == 0:
            raise InputError(f"clamp {name!r} has no nodes; check the region that selects them")
        if nodes.min() < 0 or nodes.max() >= self.film.node_count:
            raise InputError(f"clamp {name!r}: node indices must be in [0, {self.film.node_count - 1}]")
        if any(c.name == name for c in self.clamps):
            raise InputError(f"clamp name {name!r} used twice")
        for c in self.clamps:
            if np.intersect1d(c.nodes, nodes).size:
                raise InputError(f"clamps {c.name!r} and {name!r} share nodes; clamp regions must not overlap")
        self.clamps.append(Clamp(name, nodes.astype(np.int32), _axes_mask(axes)))

    def add_body(self, name: str, shape, motion=None, friction: float = 0.3) -> None:
        """A rigid, kinematic body the film touches (see :mod:`mulchwarp.bodies`).

        ``shape``: a :class:`mulchwarp.bodies.Shape` (``sphere``, ``capsule``, ``cylinder``, ``box``,
        ``plane``), a ``trimesh.Trimesh`` or a mesh file path (world coordinates at t = 0);
        ``motion``: a :class:`mulchwarp.bodies.Motion` (default static); ``friction``: Coulomb mu >= 0.
        """
        from .bodies import STATIC, Body, Motion, Shape, mesh_shape

        if any(b.name == name for b in self.bodies) or name in [c.name for c in self.clamps]:
            raise InputError(f"body name {name!r} used twice")
        if not isinstance(shape, Shape):
            shape = mesh_shape(shape)
        if motion is None:
            motion = STATIC
        if not isinstance(motion, Motion):
            raise InputError(f"motion of body {name!r} must be a mulchwarp.bodies.Motion, got {type(motion).__name__}")
        from .errors import require_range

        mu = require_range("friction", friction, 0.0, 100.0)
        self.bodies.append(Body(name, shape, motion, mu))

    def add_ground(self, height_m: float = 0.0, friction: float = 0.5, name: str = "ground") -> None:
        """A ground plane z = height_m (the film stays above it) with Coulomb friction."""
        from .bodies import plane

        self.add_body(name, plane((0.0, 0.0, float(height_m)), (0.0, 0.0, 1.0)), friction=friction)

    def add_soil(self, soil) -> None:
        """Add a soil of spheres (a :class:`mulchwarp.soil.Soil`), coupled to the film and the bodies."""
        from .soil import Soil

        if not isinstance(soil, Soil):
            raise InputError(f"soil must be a mulchwarp.soil.Soil, got {type(soil).__name__}")
        if self.soil is not None:
            raise InputError("the model has a soil already; put every particle in one Soil")
        self.soil = soil

    def finalize(self, device: str | None = None) -> Model:
        """Validate, expand per-node and per-bond arrays (SI, host), and make the Model on ``device``."""
        film, material, law = self.film, self.material, self.bond_law
        device = resolve_device(device)
        mass = material.areal_density_kg_m2 * film.node_area_m2 * self.mass_scale
        if not np.all(mass > 0.0):
            raise InputError("every node needs a positive tributary area (mass); the film has isolated nodes")
        locked = np.zeros(film.node_count, dtype=np.int32)
        group = np.full(film.node_count, -1, dtype=np.int32)
        for g, c in enumerate(self.clamps):
            locked[c.nodes] = c.axes_mask
            group[c.nodes] = g
        length0 = film.bond_length_m
        direction = film.node_pos_m[film.bond_nodes[:, 1]] - film.node_pos_m[film.bond_nodes[:, 0]]
        stiffness = np.full(film.bond_count, float(law.stiffness_N_m))
        strength = np.full(film.bond_count, float(law.break_force_N))
        if self.anisotropy is not None:
            a = self.anisotropy
            stiffness *= a.factors(direction, a.md_stiffness_factor, a.td_stiffness_factor, a.diagonal_stiffness_factor)
            strength *= a.factors(direction, a.md_strength_factor, a.td_strength_factor, None)
        if self.strength_scatter is not None:
            strength *= self.strength_scatter.factors(film.bond_count)
        bonds = BondArrays(film.bond_nodes, length0, stiffness, strength, stiffness / float(law.stiffness_N_m), mass, locked)
        bonds = dataclasses.replace(bonds, break_force_N=law.bond_break_force(bonds))
        return Model(film, material, law, bonds, node_group=group, clamps=tuple(self.clamps), mass_scale=self.mass_scale,
                     anisotropy=self.anisotropy, strength_scatter=self.strength_scatter, device=device, bodies=tuple(self.bodies), soil=self.soil)  # fmt: skip


class Model:
    """Static description of a film simulation: topology, masses, bond parameters, DOF masks.

    Made by :meth:`ModelBuilder.finalize` from host arrays (SI). Host copies (NumPy,
    ``*_np``) are kept next to the Warp arrays for analysis and export.

    Attributes:
        node_rest_pos: (N,) vec3d reference positions [m].
        node_mass, node_inv_mass: (N,) lumped mass [kg] and its inverse [1/kg].
        node_dof_locked: (N,) int32 DOF lock bits; node_group: (N,) clamp index or -1.
        bond_nodes: (B,) vec2i; bond_initial_length: (B,) L0 [m]; bond_stiffness: (B,) k [N/m].
        bond_params: (B,) vec3d (L0 [m], k [N/m], F_max [N]) packed for the force kernels.
        law_arrays: the bond law's own static arrays, by name.
    """

    def __init__(self, film: Film, material: FilmMaterial, bond_law, bonds: BondArrays, node_group: np.ndarray,
                 clamps: tuple = (), mass_scale: float = 1.0, anisotropy=None, strength_scatter=None, device=None, bodies=(), soil=None):  # fmt: skip
        self.device = resolve_device(device)
        self.film = film
        self.material = material
        self.bond_law = bond_law
        self.mass_scale = float(mass_scale)
        self.anisotropy = anisotropy
        self.strength_scatter = strength_scatter
        self.compression = bool(bond_law.compression)
        self.node_count = film.node_count
        self.bond_count = film.bond_count
        self.facet_count = film.facet_count
        self.node_radius_m = material.node_radius_m
        self._stable_dt_s: float | None = None

        self.node_mass_np = bonds.node_mass_kg
        self.node_dof_locked_np = bonds.node_dof_locked
        self.node_group_np = node_group
        self.clamp_names = tuple(c.name for c in clamps)
        self.clamp_nodes = {c.name: c.nodes for c in clamps}
        self.bond_initial_length_np = bonds.initial_length_m
        self.bond_stiffness_np = bonds.stiffness_N_m
        self.bond_break_force_np = bonds.break_force_N
        self.bond_direction_np = (film.node_pos_m[film.bond_nodes[:, 1]] - film.node_pos_m[film.bond_nodes[:, 0]]) / bonds.initial_length_m[:, None]

        d = self.device
        f64 = wp.float64
        self.node_rest_pos = wp.array(film.node_pos_m, dtype=wp.vec3d, device=d)
        self.node_mass = wp.array(bonds.node_mass_kg, dtype=f64, device=d)
        self.node_inv_mass = wp.array(1.0 / bonds.node_mass_kg, dtype=f64, device=d)
        self.node_dof_locked = wp.array(bonds.node_dof_locked, dtype=wp.int32, device=d)
        self.node_group = wp.array(node_group, dtype=wp.int32, device=d)
        self.bond_nodes = wp.array(film.bond_nodes, dtype=wp.vec2i, device=d)
        self.bond_initial_length = wp.array(bonds.initial_length_m, dtype=f64, device=d)
        self.bond_stiffness = wp.array(bonds.stiffness_N_m, dtype=f64, device=d)
        # Packed per-bond parameters, one stream per kernel argument: (L0, k, F_max) for every law.
        self.bond_params = wp.array(np.stack([bonds.initial_length_m, bonds.stiffness_N_m, bonds.break_force_N], axis=1),
                                    dtype=wp.vec3d, device=d)  # fmt: skip
        self.law_arrays = bond_law.model_arrays(bonds, d)
        from .bodies import BodySet

        self.bodies = BodySet(list(bodies), d) if bodies else None
        self.body_names = self.bodies.names if self.bodies else ()
        self.soil = None
        if soil is not None:
            from .soil import ElasticSolid, SoilModel

            # the film as a contact partner: its Young's modulus, the lattice's Poisson ratio 1/3 (docs/physics.md)
            self.soil = SoilModel(soil, ElasticSolid(material.youngs_modulus_Pa, 1.0 / 3.0), d)

    # -- derived quantities -------------------------------------------------------------------

    @property
    def bond_load_per_strain_np(self) -> np.ndarray:
        """(B,) k L0 / F_max: a bond's load as a fraction of its failure force per unit strain (0 if unbreakable)."""
        fmax = self.bond_break_force_np
        finite = np.isfinite(fmax)
        return np.where(finite, self.bond_stiffness_np * self.bond_initial_length_np / np.where(finite, fmax, 1.0), 0.0)

    @property
    def total_mass_kg(self) -> float:
        return float(self.node_mass_np.sum())

    def stable_time_step(self) -> float:
        """Largest stable explicit time step [s], for every stretch of every bond (a guaranteed limit).

        Semi-implicit Euler is stable for dt < 2 / omega_max, omega_max^2 the largest eigenvalue
        of M^-1/2 K M^-1/2 with K the tangent stiffness. Each bond's 3x3 tangent block
        k n n^T + (F/d)(I - n n^T) is at most k I (F/d < k at any stretch, for every law), so K is
        at most L (x) I_3, L the bonds' weighted graph Laplacian (fully locked nodes removed;
        partly locked nodes kept free, which can only raise it). omega_max^2 is bounded by the
        largest eigenvalue of M^-1/2 L M^-1/2, computed by Lanczos (scipy ``eigsh``), raised
        by 1e-6 for its tolerance and rounded up to 20 bits (the same step on every CPU:
        :func:`round_up_bits`); the Gershgorin bound of the same matrix (1.3-1.4 x more
        conservative, :meth:`stable_time_step_gershgorin`) is the fallback if Lanczos does not
        converge. Bonds that break or yield only lower K, so the limit holds for the whole run.
        The bond law may raise k (a Maxwell arm adds its stiffness) and shorten the step (an
        implicit dashpot, by at most sqrt(2)/2). Computed once and kept.
        """
        if self._stable_dt_s is None:
            dt = self.film_stable_dt_s
            if self.soil is not None:
                dt = min(self._with_soil_contact(dt), self.soil.soil.stable_time_step())
            self._stable_dt_s = dt
        return self._stable_dt_s

    @property
    def film_stable_dt_s(self) -> float:
        """The film's own stable step [s] (its bonds, no soil contact; inf without free nodes), computed once."""
        if getattr(self, "_film_dt_s", None) is None:
            self._film_dt_s = self._stable_time_step_spectral() if self.node_count else math.inf
        return self._film_dt_s

    def _with_soil_contact(self, film_dt: float) -> float:
        """The film's step with a soil contact's stiffness on its lightest free node: omega^2 adds up (a bound)."""
        if self.node_count == 0 or not np.isfinite(film_dt):
            return film_dt
        k = self.soil.soil.film_contact_stiffness(self.soil.film_solid)
        free = self.node_dof_locked_np != 0b111
        if not free.any():
            return film_dt
        omega2 = (2.0 / film_dt) ** 2 + k / float(self.node_mass_np[free].min())
        return 2.0 / math.sqrt(omega2)

    def _stiffness_operator(self):
        """(free mask, M^-1/2 L M^-1/2 over the free nodes as a scipy sparse matrix) of the bound above."""
        import scipy.sparse as sp

        k = self.bond_law.stiffness_bound(self.bond_stiffness_np)
        m = self.node_mass_np
        i, j = self.film.bond_nodes[:, 0], self.film.bond_nodes[:, 1]
        free = self.node_dof_locked_np != 0b111
        n = self.node_count
        diag = np.zeros(n)
        np.add.at(diag, i, k)
        np.add.at(diag, j, k)
        both = free[i] & free[j]
        lap = sp.coo_matrix((np.concatenate([-k[both], -k[both], diag]),
                             (np.concatenate([i[both], j[both], np.arange(n)]), np.concatenate([j[both], i[both], np.arange(n)]))),
                            shape=(n, n)).tocsr()  # fmt: skip
        s = sp.diags(1.0 / np.sqrt(m))
        a = (s @ lap @ s).tocsr()
        idx = np.flatnonzero(free)
        return free, a[idx][:, idx]

    def _stable_time_step_spectral(self) -> float:
        free, a = self._stiffness_operator()
        if not free.any():
            return math.inf  # nothing integrates freely: every step is stable
        lam = None
        if a.shape[0] <= 64:
            lam = float(np.linalg.eigvalsh(a.toarray()).max())
        else:
            from scipy.sparse.linalg import ArpackNoConvergence, eigsh

            if a.shape[0] <= LANCZOS_TIGHT_MAX_NODES:
                # the round-2 path, kept so every protocol's step stays what its documented runs used (since round 2
                # session 33 rounded to 20 bits below; the tear's crack path and the needle's perforation hinge on
                # the step: docs/tear.md, docs/puncture.md).
                # Its constant start vector has little part in the top modes of a symmetric lattice: on the 15k-node
                # tear specimen it converges 1.2e-5 below lambda_max, which the protocols' dt_safety (0.79-0.9) covers.
                v0, tol, maxiter, margin = np.ones(a.shape[0]), 1e-9, 20 * a.shape[0], 0.0
            else:
                # big films: a seeded random start and a loose tolerance (tol 1e-9 took 11 s at 40k nodes and over
                # 10 min at 250k; 1e-4 takes 3 s at 250k). The Ritz value is then at most 4e-6 below lambda_max
                # (checked against tol 1e-9 up to 250k nodes), and LANCZOS_MARGIN covers that 25 times over.
                v0, tol, maxiter, margin = np.random.default_rng(20260).standard_normal(a.shape[0]), LANCZOS_TOL, 3000, LANCZOS_MARGIN
            try:
                lam = float(eigsh(a, k=1, which="LA", tol=tol, maxiter=maxiter, v0=v0, return_eigenvectors=False)[0])
            except ArpackNoConvergence:
                log.warning("stable step: Lanczos did not converge on %d nodes; using the Gershgorin bound", a.shape[0])
                lam = None
            if lam is not None:
                lam *= 1.0 + margin
        if lam is None or not np.isfinite(lam) or lam <= 0.0:
            return self.stable_time_step_gershgorin()
        return 2.0 / math.sqrt(round_up_bits(lam * (1.0 + 1e-6), STEP_EIGENVALUE_BITS)) * self.bond_law.stable_dt_factor()

    def stable_time_step_gershgorin(self) -> float:
        """The Gershgorin bound of the limit above [s] (row sums of M^-1/2 L M^-1/2; what round 1 used)."""
        k = self.bond_law.stiffness_bound(self.bond_stiffness_np)
        m = self.node_mass_np
        i, j = self.film.bond_nodes[:, 0], self.film.bond_nodes[:, 1]
        free = self.node_dof_locked_np != 0b111
        cross = k / np.sqrt(m[i] * m[j])  # off-diagonal blocks; none towards a fully locked node
        lam = np.zeros(self.node_count)
        np.add.at(lam, i, k / m[i] + cross * free[j])
        np.add.at(lam, j, k / m[j] + cross * free[i])
        if not free.any():
            return math.inf
        lam_max = float(lam[free].max())
        return 2.0 / math.sqrt(lam_max) * self.bond_law.stable_dt_factor()

    def check_time_step(self, dt: float) -> float:
        """Return dt if 0 < dt <= stable limit, else raise InputError naming the limit."""
        dt = require_finite_positive("dt_s", dt, "s")
        limit = self.stable_time_step()
        if dt > limit:
            raise InputError(f"dt_s = {dt:.4g} s is above the stable limit {limit:.4g} s of this model; use dt_s <= {limit:.4g}")
        return dt

    # -- factories ---------------------------------------------------------------------------

    def state(self) -> State:
        """A State at rest in the reference configuration, all bonds intact."""
        return State(self)

    def control(self) -> Control:
        """A Control with every clamp at rest."""
        return Control(self)


class State:
    """What a step reads and writes.

    Attributes:
        node_pos: (N,) vec3d positions [m].
        node_vel: (N,) vec3d velocities [m/s].
        node_force: (N,) vec3d total force of every force term [N]; zero between steps
            (the integrator consumes and clears it), filled by :meth:`Solver.measure`.
        node_contact_mass: (N,) float64 the mass [kg] x stability budget the soil contacts of this step
            need on each node to integrate stably (the integrator consumes and clears it; zero between steps).
        sim_step: (1,) int64 steps taken.
        sim_time: (1,) float64 simulated time [s].
        bond_broken_step: (B,) int64 failure mask: -1 intact, else the step at which it broke.
        bond_failure_force: (B,) float64 force at failure [N] (0 while intact).
        plus the bond law's per-bond state (``model.bond_law.initial_state``), e.g.
        ``bond_rest_length`` (elastoplastic: the current, plastic rest length [m]),
        ``bond_maxwell_force`` (viscoelastic [N]), ``bond_max_stretch`` (cohesive damage [m]).
    """

    def __init__(self, model: Model):
        d = model.device
        self._model = model
        self.node_pos = wp.clone(model.node_rest_pos)
        self.node_vel = wp.zeros(model.node_count, dtype=wp.vec3d, device=d)
        self.node_force = wp.zeros(model.node_count, dtype=wp.vec3d, device=d)
        self.node_contact_mass = wp.zeros(model.node_count, dtype=wp.float64, device=d)
        self.sim_step = wp.zeros(1, dtype=wp.int64, device=d)
        self.sim_time = wp.zeros(1, dtype=wp.float64, device=d)
        self.bond_broken_step = wp.array(np.full(model.bond_count, -1, dtype=np.int64), dtype=wp.int64, device=d)
        self.bond_failure_force = wp.zeros(model.bond_count, dtype=wp.float64, device=d)
        self.law_state_names = ()
        law_state = model.bond_law.initial_state(model)
        for name, arr in law_state.items():
            setattr(self, name, arr)
        self.law_state_names = tuple(law_state)
        if model.bodies is not None:
            for name, arr in model.bodies.initial_state(model).items():
                setattr(self, name, arr)
        if model.soil is not None:
            for name, arr in model.soil.initial_state(model).items():
                setattr(self, name, arr)

    def arrays(self) -> dict:
        """Every Warp array of this state, by name."""
        return {k: v for k, v in vars(self).items() if isinstance(v, wp.array)}

    def assign(self, other: State) -> None:
        """Copy every array of ``other`` into this state."""
        for name, arr in self.arrays().items():
            wp.copy(arr, getattr(other, name))

    @property
    def step_count(self) -> int:
        return int(self.sim_step.numpy()[0])

    @property
    def time_s(self) -> float:
        return float(self.sim_time.numpy()[0])

    def bond_intact(self) -> np.ndarray:
        """(B,) bool: True where the bond is intact."""
        return self.bond_broken_step.numpy() < 0


class Control:
    """What the user drives: the prescribed velocity of the locked axes of clamp nodes [m/s]."""

    def __init__(self, model: Model):
        self._model = model
        self._velocity = np.zeros((model.node_count, 3))
        self.clamp_velocity_m_s = {name: np.zeros(3) for name in model.clamp_names}
        self.node_drive_velocity = wp.zeros(model.node_count, dtype=wp.vec3d, device=model.device)
        self.max_drive_speed_m_s = 0.0  # fastest clamp or body [m/s], for the solver's per-step motion check
        self.body_velocity_m_s = {}
        self.body_angular_velocity_rad_s = {}
        if model.bodies is not None:
            d = model.device
            for b in model.bodies.bodies:
                self.body_velocity_m_s[b.name] = np.array(b.motion.velocity_m_s)
                self.body_angular_velocity_rad_s[b.name] = np.array(b.motion.angular_velocity_rad_s)
            self.body_velocity = wp.array([b.motion.velocity_m_s for b in model.bodies.bodies], dtype=wp.vec3d, device=d)
            self.body_omega = wp.array([b.motion.angular_velocity_rad_s for b in model.bodies.bodies], dtype=wp.vec3d, device=d)
            self._update_max_speed()

    def set_clamp_velocity(self, name: str, velocity_m_s) -> None:
        """Move the locked axes of clamp ``name`` at ``velocity_m_s`` (3 components) [m/s]."""
        if name not in self._model.clamp_nodes:
            raise InputError(f"unknown clamp {name!r}; the model has {list(self._model.clamp_names)}")
        v = np.asarray(velocity_m_s, dtype=np.float64).reshape(-1)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise InputError(f"velocity_m_s of clamp {name!r} must be 3 finite numbers, got {velocity_m_s!r}")
        self.clamp_velocity_m_s[name] = v.copy()
        self._velocity[self._model.clamp_nodes[name]] = v
        self.node_drive_velocity.assign(self._velocity)
        self._update_max_speed()

    def set_body_motion(self, name: str, velocity_m_s=None, angular_velocity_rad_s=None) -> None:
        """Set the velocity [m/s] of body ``name``'s pivot and its angular velocity [rad/s] about it."""
        if name not in self.body_velocity_m_s:
            raise InputError(f"unknown body {name!r}; the model has {list(self.body_velocity_m_s)}")
        k = self._model.body_names.index(name)
        for value, store, arr, what in ((velocity_m_s, self.body_velocity_m_s, "body_velocity", "velocity_m_s"),
                                        (angular_velocity_rad_s, self.body_angular_velocity_rad_s, "body_omega", "angular_velocity_rad_s")):  # fmt: skip
            if value is None:
                continue
            v = np.asarray(value, dtype=np.float64).reshape(-1)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InputError(f"{what} of body {name!r} must be 3 finite numbers, got {value!r}")
            store[name] = v.copy()
            host = getattr(self, arr).numpy()
            host[k] = v
            getattr(self, arr).assign(host)
        self._update_max_speed()

    def _update_max_speed(self) -> None:
        speeds = [float(np.linalg.norm(u)) for u in self.clamp_velocity_m_s.values()]
        if self._model.bodies is not None:
            for b in self._model.bodies.bodies:
                reach = 0.0
                if b.shape.mesh is not None:
                    reach = float(np.max(np.linalg.norm(np.asarray(b.shape.mesh.vertices) - np.asarray(b.motion.pivot_m), axis=1)))
                k = self._model.bodies.names.index(b.name)
                speeds.append(max(float(np.linalg.norm(self.body_velocity_m_s[b.name])), self._model.bodies.key_max_speed[k])
                              + reach * max(float(np.linalg.norm(self.body_angular_velocity_rad_s[b.name])),
                                            self._model.bodies.key_max_omega[k]))  # fmt: skip
        self.max_drive_speed_m_s = max(speeds, default=0.0)
