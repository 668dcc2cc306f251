"""Warp device code of mulchwarp (installed as ``mulchwarp.kernels``).

Kernels take arrays and scalars only, never host objects, so each can be
launched on hand-made arrays in a test and compared with a NumPy reference.
"""

from .bonds import (
    LAW_ELASTIC,
    LAW_ELASTOPLASTIC,
    LAW_VISCOELASTIC,
    bond_forces_elastic,
    bond_forces_elastoplastic,
    bond_forces_viscoelastic,
    bond_measure,
)
from . import bonds, nodes  # noqa: F401 - the modules themselves, for wp.load_module
from .nodes import group_force_sum, node_integrate, node_measure

__all__ = [
    "bonds",
    "nodes",
    "LAW_ELASTIC",
    "LAW_ELASTOPLASTIC",
    "LAW_VISCOELASTIC",
    "bond_forces_elastic",
    "bond_forces_elastoplastic",
    "bond_forces_viscoelastic",
    "bond_measure",
    "group_force_sum",
    "node_integrate",
    "node_measure",
]
