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
import math

import numpy as np
import warp as wp

from .bondlaw import Anisotropy, ElasticBond, ElastoplasticBond, StrengthScatter, ViscoelasticBond
from .errors import InputError, require_finite_positive
from .film import Film
from .material import FilmMaterial

AXES = "xyz"


def _axes_mask(axes: str) -> int:
    axes = axes.lower()
    if not axes or any(a not in AXES for a in axes):
        raise InputError(f"axes must be a non-empty combination of 'x', 'y', 'z', got {axes!r}")
    return sum(1 << AXES.index(a) for a in set(axes))


@dataclasses.dataclass
class _Clamp:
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

    def __init__(self, film: Film, material: FilmMaterial, bond_law, mass_scale: float = 1.0):
        if not isinstance(film, Film):
            raise InputError(f"film must be a mulchwarp Film, got {type(film).__name__}")
        if not isinstance(material, FilmMaterial):
            raise InputError(f"material must be a FilmMaterial, got {type(material).__name__}")
        if not isinstance(bond_law, (ElasticBond, ElastoplasticBond, ViscoelasticBond)):
            raise InputError(f"bond_law must be ElasticBond, ElastoplasticBond or ViscoelasticBond, got {type(bond_law).__name__}")
        self.film = film
        self.material = material
        self.bond_law = bond_law
        self.mass_scale = require_finite_positive("mass_scale", mass_scale)
        self.anisotropy: Anisotropy | None = None
        self.strength_scatter: StrengthScatter | None = None
        self._clamps: list[_Clamp] = []

    def add_clamp(self, name: str, nodes, axes: str = "xyz") -> None:
        """Lock ``axes`` of ``nodes``; they move at the clamp's prescribed velocity (Control), 0 by default."""
        nodes = np.unique(np.asarray(nodes, dtype=np.int64))
        if nodes.size == 0:
            raise InputError(f"clamp {name!r} has no nodes; check the region that selects them")
        if nodes.min() < 0 or nodes.max() >= self.film.node_count:
            raise InputError(f"clamp {name!r}: node indices must be in [0, {self.film.node_count - 1}]")
        if any(c.name == name for c in self._clamps):
            raise InputError(f"clamp name {name!r} used twice")
        for c in self._clamps:
            if np.intersect1d(c.nodes, nodes).size:
                raise InputError(f"clamps {c.name!r} and {name!r} share nodes; clamp regions must not overlap")
        self._clamps.append(_Clamp(name, nodes.astype(np.int32), _axes_mask(axes)))

    def finalize(self, device: str | None = None) -> Model:
        """Validate, expand per-bond parameters, and upload everything to ``device``."""
        return Model(self, device)


class Model:
    """Static description of a film simulation: topology, masses, bond parameters, DOF masks.

    Host copies (NumPy, ``*_np``) are kept next to the Warp arrays for analysis and export.
    """

    def __init__(self, builder: ModelBuilder, device: str | None):
        film, material, law = builder.film, builder.material, builder.bond_law
        self.device = resolve_device(device)
        self.film = film
        self.material = material
        self.bond_law = law
        self.mass_scale = builder.mass_scale
        self.anisotropy = builder.anisotropy
        self.strength_scatter = builder.strength_scatter
        self.compression = bool(law.compression)
        self.node_count = film.node_count
        self.bond_count = film.bond_count
        self.facet_count = film.facet_count
        self.node_radius_m = material.node_radius_m
        self._stable_dt_s: float | None = None

        mass = material.areal_density_kg_m2 * film.node_area_m2 * builder.mass_scale
        if not np.all(mass > 0.0):
            raise InputError("every node needs a positive tributary area (mass); the film has isolated nodes")
        self.node_mass_np = mass
        locked = np.zeros(self.node_count, dtype=np.int32)
        group = np.full(self.node_count, -1, dtype=np.int32)
        self.clamp_names = tuple(c.name for c in builder._clamps)
        self.clamp_nodes = {c.name: c.nodes for c in builder._clamps}
        for g, c in enumerate(builder._clamps):
            locked[c.nodes] = c.axes_mask
            group[c.nodes] = g
        self.node_dof_locked_np = locked
        self.node_group_np = group

        rest = film.bond_length_m
        direction = film.node_pos_m[film.bond_nodes[:, 1]] - film.node_pos_m[film.bond_nodes[:, 0]]
        stiffness = np.full(self.bond_count, float(law.stiffness_N_m))
        strength = np.full(self.bond_count, float(law.break_force_N))
        if builder.anisotropy is not None:
            a = builder.anisotropy
            stiffness *= a.factors(direction, a.md_stiffness_factor, a.td_stiffness_factor, a.diagonal_stiffness_factor)
            strength *= a.factors(direction, a.md_strength_factor, a.td_strength_factor, None)
        if isinstance(law, ElasticBond) and math.isfinite(law.break_strain):
            strength = np.minimum(strength, stiffness * rest * float(law.break_strain))
        if builder.strength_scatter is not None:
            strength *= builder.strength_scatter.factors(self.bond_count)
        self.bond_rest_length_np = rest
        self.bond_stiffness_np = stiffness
        self.bond_break_force_np = strength
        self.bond_direction_np = direction / rest[:, None]

        d = self.device
        f64 = wp.float64
        self.node_rest_pos = wp.array(film.node_pos_m, dtype=wp.vec3d, device=d)
        self.node_mass = wp.array(mass, dtype=f64, device=d)
        self.node_inv_mass = wp.array(1.0 / mass, dtype=f64, device=d)
        self.node_dof_locked = wp.array(locked, dtype=wp.int32, device=d)
        self.node_group = wp.array(group, dtype=wp.int32, device=d)
        self.bond_nodes = wp.array(film.bond_nodes, dtype=wp.vec2i, device=d)
        self.bond_rest_length = wp.array(rest, dtype=f64, device=d)
        self.bond_stiffness = wp.array(stiffness, dtype=f64, device=d)
        # Packed per-bond parameters, one stream per kernel argument: (rest length, k, F_max) for
        # every law, plus the law's own triple.
        self.bond_params = wp.array(np.stack([rest, stiffness, strength], axis=1), dtype=wp.vec3d, device=d)
        ratio = stiffness / float(law.stiffness_N_m)  # anisotropy scales the law's stiffness-like parameters alike
        self.bond_law_params = None
        if isinstance(law, ElastoplasticBond):
            plastic = np.stack(
                [float(law.yield_force_N) * ratio, float(law.hardening_stiffness_N_m) * ratio, np.full(self.bond_count, float(law.break_strain))],
                axis=1,
            )
            self.bond_law_params = wp.array(plastic, dtype=wp.vec3d, device=d)  # (F_y, H, break strain)
            table = law.table_array()
            self.hardening_table_size = int(table.shape[0])
            self.hardening_table = wp.array(table if table.size else np.zeros((1, 2)), dtype=wp.vec2d, device=d)
        if isinstance(law, ViscoelasticBond):
            visco = np.stack(
                [float(law.damping_N_s_m) * ratio, float(law.maxwell_stiffness_N_m) * ratio, np.full(self.bond_count, float(law.maxwell_time_s))],
                axis=1,
            )
            self.bond_law_params = wp.array(visco, dtype=wp.vec3d, device=d)  # (c, k_M, tau)

    # -- derived quantities -------------------------------------------------------------------

    @property
    def total_mass_kg(self) -> float:
        return float(self.node_mass_np.sum())

    def stable_time_step(self) -> float:
        """Largest stable explicit time step [s] (a guaranteed bound).

        Semi-implicit Euler is stable for dt < 2 / omega_max. omega_max^2 is bounded by
        the Gershgorin bound of M^-1/2 K M^-1/2 with each bond's 3x3 tangent block of
        spectral norm k (true for any stretch, since F/d < k):
        lambda_i = sum_b k_b (1/m_i + [j not locked] / sqrt(m_i m_j)) over the bonds b = (i, j).
        A Maxwell arm adds its stiffness; a Kelvin-Voigt dashpot shortens the step by the
        factor sqrt(1 + zeta^2) - zeta of the most damped mode.
        The model is static, so the bound is computed once and kept.
        """
        if self._stable_dt_s is None:
            self._stable_dt_s = self._stable_time_step_bound()
        return self._stable_dt_s

    def _stable_time_step_bound(self) -> float:
        k = self.bond_stiffness_np.copy()
        if isinstance(self.bond_law, ViscoelasticBond):
            k = k * (1.0 + float(self.bond_law.maxwell_stiffness_N_m) / float(self.bond_law.stiffness_N_m))
        m = self.node_mass_np
        i, j = self.film.bond_nodes[:, 0], self.film.bond_nodes[:, 1]
        free = self.node_dof_locked_np != 0b111
        cross = k / np.sqrt(m[i] * m[j])  # off-diagonal blocks; none towards a fully locked node
        lam = np.zeros(self.node_count)
        np.add.at(lam, i, k / m[i] + cross * free[j])
        np.add.at(lam, j, k / m[j] + cross * free[i])
        if not free.any():
            return math.inf  # nothing integrates freely: every step is stable
        lam_max = float(lam[free].max())
        dt = 2.0 / math.sqrt(lam_max)
        if isinstance(self.bond_law, ViscoelasticBond) and self.bond_law.damping_N_s_m > 0.0:
            # Dashpots (same pattern as the springs, c_b = ratio k_b): 2 zeta omega_max <= ratio lambda_max,
            # and the explicit step of a damped oscillator is stable for dt < 2/omega (sqrt(1 + zeta^2) - zeta).
            ratio = float(self.bond_law.damping_N_s_m) / float(self.bond_law.stiffness_N_m)  # c / k
            zeta = 0.5 * ratio * math.sqrt(lam_max)
            dt *= math.sqrt(1.0 + zeta * zeta) - zeta
        return dt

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
        sim_step: (1,) int32 steps taken.
        sim_time: (1,) float64 simulated time [s].
        bond_broken_step: (B,) int32 failure mask: -1 intact, else the step at which it broke.
        bond_failure_force: (B,) float64 force at failure [N] (0 while intact).
        bond_rest_length: (B,) float64 current rest length [m] (grows under plastic flow).
        bond_maxwell_force: (B,) float64 Maxwell-arm force [N] (viscoelastic law).
    """

    def __init__(self, model: Model):
        d = model.device
        self.node_pos = wp.clone(model.node_rest_pos)
        self.node_vel = wp.zeros(model.node_count, dtype=wp.vec3d, device=d)
        self.sim_step = wp.zeros(1, dtype=wp.int32, device=d)
        self.sim_time = wp.zeros(1, dtype=wp.float64, device=d)
        self.bond_broken_step = wp.array(np.full(model.bond_count, -1, dtype=np.int32), dtype=wp.int32, device=d)
        self.bond_failure_force = wp.zeros(model.bond_count, dtype=wp.float64, device=d)
        self.bond_rest_length = wp.clone(model.bond_rest_length)
        self.bond_maxwell_force = wp.zeros(model.bond_count, dtype=wp.float64, device=d)

    def assign(self, other: State) -> None:
        """Copy every array of ``other`` into this state."""
        for name, arr in vars(self).items():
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
