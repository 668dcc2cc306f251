"""Bond laws as plugins: one module per law, found and registered here.

A law is a frozen dataclass deriving from :class:`BondLaw` (its parameters, SI)
and decorated with :func:`register`. Everything the engine needs from a law is
on the class, so Model, State, Solver, config and CLI iterate over
:data:`BOND_LAWS` and never dispatch on a law's type:

* ``name`` (the ``bond_law`` config value), ``summary`` (one line for ``--help``);
* ``config_fields``: the config inputs it adds (name -> (type, :func:`mulchwarp.fields.param`)),
  which become keys of :class:`mulchwarp.config.FilmRunConfig`, TOML keys and CLI flags;
  ``from_config`` makes the law from a config and the calibrated stiffness / strength;
* ``bond_break_force``: the per-bond failure force (default: the one given);
* ``model_arrays``: the law's own static per-bond arrays (uploaded once, in the Model);
* ``initial_state``: its per-bond state arrays (in every State, copied by ``assign``);
* ``stiffness_bound`` / ``stable_dt_factor``: what the law adds to the stable-step bound;
* ``launch``: its force kernel (``mulchwarp.kernels.bonds``), which adds forces into
  ``node_force`` and, in measure mode, its stored energy into ``energy``.

Adding a law is one module here, its kernel function, and its tests.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from typing import ClassVar

import numpy as np

from ..errors import InputError, require_finite_positive

BOND_LAWS: dict = {}


@dataclasses.dataclass(frozen=True)
class BondArrays:
    """Per-bond host data (SI) a law may build its arrays from.

    Attributes:
        bond_nodes: (B, 2) int32 node indices.
        initial_length_m: (B,) initial (reference) bond length L0 [m].
        stiffness_N_m: (B,) bond stiffness after modifiers [N/m].
        break_force_N: (B,) breaking / peak force after modifiers [N].
        stiffness_ratio: (B,) per-bond stiffness / the law's stiffness (anisotropy).
        node_mass_kg: (N,) lumped node masses [kg].
        node_dof_locked: (N,) int32 DOF lock bits (7: fully locked).
    """

    bond_nodes: np.ndarray
    initial_length_m: np.ndarray
    stiffness_N_m: np.ndarray
    break_force_N: np.ndarray
    stiffness_ratio: np.ndarray
    node_mass_kg: np.ndarray
    node_dof_locked: np.ndarray


class BondLaw:
    """Base of the bond laws. Every law is a frozen dataclass with at least these fields:

    Attributes:
        stiffness_N_m: k_n [N/m].
        break_force_N: F_max (or the peak force of a softening law) [N]; inf: never by force.
        compression: bonds also push when shorter than rest (YADE's standard PFacet bond).
    """

    stiffness_N_m: float
    break_force_N: float
    compression: bool

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    #: the response depends on the loading rate (no adaptive loading, :class:`mulchwarp.protocol.LoadPacer`)
    rate_dependent: ClassVar[bool] = False
    config_fields: ClassVar[dict] = {}

    def __post_init__(self):
        require_finite_positive("stiffness_N_m", self.stiffness_N_m, "N/m")
        if not (float(self.break_force_N) > 0.0):
            raise InputError(f"break_force_N must be > 0 [N] (inf: unbreakable), got {self.break_force_N!r}")

    # -- configuration --------------------------------------------------------------------

    @classmethod
    def from_config(cls, cfg, stiffness_N_m: float, break_force_N: float) -> BondLaw:  # pragma: no cover - abstract
        raise NotImplementedError

    @classmethod
    def check_config(cls, cfg) -> None:
        """Validate this law's config fields (called for every config, so defaults must pass)."""

    # -- arrays -----------------------------------------------------------------------------

    def bond_break_force(self, bonds: BondArrays) -> np.ndarray:
        """(B,) failure force of each bond [N]."""
        return bonds.break_force_N

    def model_arrays(self, bonds: BondArrays, device) -> dict:
        """The law's own static per-bond Warp arrays, by name."""
        return {}

    def initial_state(self, model) -> dict:
        """The law's per-bond state arrays of a fresh State, by name (attributes of the State)."""
        return {}

    def stiffness_bound(self, bond_stiffness_N_m: np.ndarray) -> np.ndarray:
        """(B,) bound on each bond's tangent stiffness [N/m] for the stable-step estimate."""
        return bond_stiffness_N_m

    def stable_dt_factor(self) -> float:
        """Factor on the undamped stable step (< 1 where the law damps)."""
        return 1.0

    def diagnostics(self, model, dt_s: float) -> dict:
        """Numbers about how the law behaves at this step (reported in the summary); a ``warnings`` list is logged before a run."""
        return {}

    # -- the force kernel ---------------------------------------------------------------------

    def launch(self, model, state_in, state_out, node_force, energy, mode: int, dt_s: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def parameters(self) -> dict:
        return {"name": self.name, **dataclasses.asdict(self)}


def register(cls):
    """Class decorator: add a law to :data:`BOND_LAWS` under ``cls.name``."""
    if not cls.name or cls.name in BOND_LAWS:
        raise ValueError(f"bond law name {cls.name!r} missing or registered twice")
    BOND_LAWS[cls.name] = cls
    return cls


def law_config_fields() -> list:
    """Every registered law's config fields as (name, type, field), each name once."""
    seen, out = {}, []
    for law in BOND_LAWS.values():
        for name, (typ, field) in law.config_fields.items():
            if name in seen:
                raise ValueError(f"config field {name!r} declared by both {seen[name]} and {law.name}")
            seen[name] = law.name
            out.append((name, typ, field))
    return out


def launch_common(model, state_in, state_out, mode: int):
    """The leading state arguments every law kernel takes, and the failure outputs."""
    return (
        [state_in.node_pos, state_in.sim_step, state_in.bond_broken_step, state_in.bond_failure_force],
        [state_out.bond_broken_step, state_out.bond_failure_force],
    )


def _discover() -> None:
    for module in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name != "elastic"):  # the default first
        importlib.import_module(f"{__name__}.{module.name}")


_discover()

ElasticBond = BOND_LAWS["elastic"]
ElastoplasticBond = BOND_LAWS["elastoplastic"]
ViscoelasticBond = BOND_LAWS["viscoelastic"]
CohesiveBond = BOND_LAWS["cohesive"]
