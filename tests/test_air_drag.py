"""Air drag on the film: a flat piece falls at the closed-form terminal speed; edge-on it falls freely; torn facets feel none."""

from __future__ import annotations

import math

import numpy as np
import pytest

import mulchwarp as mw

G = 9.81
CD, RHO_AIR = 1.2, 1.2


def _falling(orientation: str, drag=True, t_end=0.25, frames=5):
    """A 3 x 3 mm patch of soft 10 um film falling from rest under gravity: (times, mean z velocity, model, state)."""
    film = mw.rectangle_film(0.003, 0.003, 1e-3)
    if orientation == "edge-on":  # the sheet in the x-z plane: its normal is horizontal
        p = film.node_pos_m
        film = mw.Film(np.c_[p[:, 0], np.zeros(len(p)), p[:, 1]], film.facet_nodes, film.bond_nodes, film.facet_bonds, film.topology,
                       film.spacing_m)  # fmt: skip
    material = mw.FilmMaterial(thickness_m=1e-5, density_kg_m3=920.0, youngs_modulus_Pa=2e4)
    model = mw.ModelBuilder(film, material, mw.ElasticBond(1e-2)).finalize("cpu")
    solver = mw.Solver(model, gravity_m_s2=(0.0, 0.0, -G))
    if drag:
        solver.add_force_term(mw.AirDrag(model, CD, RHO_AIR))
    state, control = model.state(), model.control()
    dt = 0.5 * solver.stable_dt_s
    n = int(round(t_end / frames / dt))
    t, v = [], []
    for _ in range(frames):
        solver.advance(state, control, dt, n)
        t.append(state.time_s)
        v.append(float(np.average(state.node_vel.numpy()[:, 2], weights=model.node_mass_np)))
    return np.array(t), np.array(v), model, state


def test_a_flat_film_falls_at_the_terminal_speed_of_quadratic_drag():
    t, v, model, _ = _falling("flat")
    v_t = math.sqrt(2.0 * 920.0 * 1e-5 * G / (RHO_AIR * CD))  # m g = 1/2 rho C_d A v^2, m / A = rho_film t
    np.testing.assert_allclose(-v, v_t * np.tanh(G * t / v_t), rtol=0.01)  # v(t) of quadratic drag from rest
    assert -v[-1] == pytest.approx(v_t, rel=0.005)


def test_an_edge_on_film_feels_no_drag_and_falls_freely():
    t, v, _, _ = _falling("edge-on", t_end=0.05)
    np.testing.assert_allclose(v, -G * t, rtol=1e-6)


def test_torn_facets_feel_no_drag():
    # every bond broken: no intact facet, so the nodes fall freely even lying flat
    film = mw.rectangle_film(0.002, 0.002, 1e-3)
    model = mw.ModelBuilder(film, mw.FilmMaterial(thickness_m=1e-5, density_kg_m3=920.0, youngs_modulus_Pa=2e4), mw.ElasticBond(1e-2)).finalize("cpu")
    solver = mw.Solver(model, gravity_m_s2=(0.0, 0.0, -G))
    solver.add_force_term(mw.AirDrag(model))
    state, control = model.state(), model.control()
    state.bond_broken_step.assign(np.zeros(model.bond_count, dtype=np.int64))
    dt = 0.5 * solver.stable_dt_s
    solver.advance(state, control, dt, 200)
    np.testing.assert_allclose(state.node_vel.numpy()[:, 2], -G * state.time_s, rtol=1e-9)
    with pytest.raises(mw.InputError, match="drag_coefficient"):
        mw.AirDrag(model, drag_coefficient=-1.0)
