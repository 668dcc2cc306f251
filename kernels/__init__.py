"""Warp device code of mulchwarp (installed as ``mulchwarp.kernels``).

Kernels take arrays and scalars only, never host objects, so each can be
launched on hand-made arrays in a test and compared with a NumPy reference.
"""

from . import bonds, contact, nodes, soil  # noqa: F401 - the modules themselves, for wp.load_module
from .bonds import (
    bond_forces_cohesive,
    bond_forces_elastic,
    bond_forces_elastoplastic,
    bond_forces_viscoelastic,
    bond_strain,
)
from .nodes import group_force_sum, node_gravity_forces, node_integrate, node_measure

__all__ = [
    "bonds",
    "contact",
    "nodes",
    "soil",
    "bond_forces_cohesive",
    "bond_forces_elastic",
    "bond_forces_elastoplastic",
    "bond_forces_viscoelastic",
    "bond_strain",
    "group_force_sum",
    "node_gravity_forces",
    "node_integrate",
    "node_measure",
]
