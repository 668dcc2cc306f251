"""Force terms: the stages of a step between "clear forces" and "integrate".

A step is (see :meth:`mulchwarp.solver.Solver.step`)::

    clear node_force -> for each term: term.eval(... node_force ...) -> integrate

A force term is any object with

* ``name``: a short name (reported, and used by ``Solver.force_term``);
* ``modules``: the Warp kernel modules it launches (loaded before graph capture);
* ``eval(model, state_in, state_out, control, contacts, node_force, energy, mode, dt_s)``:
  add its forces [N] into ``node_force``; in ``mode`` 0 (measure) change no state and
  add any stored energy [J] into ``energy[0]``; in modes 1/2 (a step) update its own
  state from ``state_in`` into ``state_out`` (the same object in mode 2).

Clamp reactions are measured over every registered term, so a contact or soil term
added later shows up in the clamp forces without further wiring.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from mulchwarp import kernels

from .errors import InputError


class BondForces:
    """The film's bonds: the model's bond law (a plugin of :mod:`mulchwarp.laws`)."""

    name = "bonds"
    modules = (kernels.bonds,)

    def eval(self, model, state_in, state_out, control, contacts, node_force, energy, mode: int, dt_s: float) -> None:
        model.bond_law.launch(model, state_in, state_out, node_force, energy, mode, dt_s)


class GravityForce:
    """The weight m g of every node."""

    name = "gravity"
    modules = (kernels.nodes,)

    def __init__(self, gravity_m_s2):
        g = np.asarray(gravity_m_s2, dtype=np.float64).reshape(-1)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise InputError(f"gravity_m_s2 must be 3 finite numbers [m/s^2], got {gravity_m_s2!r}")
        self.gravity_m_s2 = g
        self._g = wp.vec3d(*g)

    def eval(self, model, state_in, state_out, control, contacts, node_force, energy, mode: int, dt_s: float) -> None:
        wp.launch(kernels.node_gravity_forces, dim=model.node_count, inputs=[model.node_mass, self._g], outputs=[node_force],
                  device=model.device)  # fmt: skip


class AirDrag:
    """Still air on the film: quadratic drag on the normal motion of every intact facet (a thin sheet's drag).

    F = -1/2 rho_air C_d A |v.n| (v.n) n per facet, a third to each of its nodes (kernel
    :func:`mulchwarp.kernels.nodes.facet_air_drag_forces`). A 10 um PE film has 108 m^2 of face
    per kg, so air matters as soon as it moves: lifted at 1.4 m/s it feels 13 times its weight,
    and a flat piece falls at a terminal 0.35 m/s (C_d 1.2). Edge-on motion feels none (skin
    friction, ~1 % of it, is left out).
    """

    name = "air_drag"
    modules = (kernels.nodes,)

    def __init__(self, model, drag_coefficient: float = 1.2, air_density_kg_m3: float = 1.2):
        from .errors import require_range

        self.drag_coefficient = require_range("drag_coefficient", drag_coefficient, 0.0, 10.0)
        self.air_density_kg_m3 = require_range("air_density_kg_m3", air_density_kg_m3, 0.0, 100.0, "kg/m^3")
        film = model.film
        self._facets = wp.array(film.facet_nodes, dtype=wp.vec3i, device=model.device)
        self._facet_bonds = wp.array(film.facet_bonds, dtype=wp.vec3i, device=model.device)
        self._half_rho_cd = 0.5 * self.air_density_kg_m3 * self.drag_coefficient

    def eval(self, model, state_in, state_out, control, contacts, node_force, energy, mode: int, dt_s: float) -> None:
        if model.facet_count == 0 or self._half_rho_cd == 0.0:
            return
        wp.launch(kernels.nodes.facet_air_drag_forces, dim=model.facet_count,
                  inputs=[self._facets, self._facet_bonds, wp.float64(self._half_rho_cd), state_in.bond_broken_step, state_in.node_pos,
                          state_in.node_vel], outputs=[node_force], device=model.device)  # fmt: skip


def default_force_terms(gravity_m_s2=(0.0, 0.0, 0.0)) -> list:
    """Bonds, plus gravity when it is not zero."""
    terms: list = [BondForces()]
    gravity = GravityForce(gravity_m_s2)
    if np.any(gravity.gravity_m_s2 != 0.0):
        terms.append(gravity)
    return terms
