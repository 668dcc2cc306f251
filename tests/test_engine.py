"""Solver-level physics: invariants, determinism, energy, stability limit, small-strain stiffness."""

import math

import numpy as np
import pytest

import mulchwarp as mw


def _pull(model, speed_m_s, steps, damping=0.2, dt=None, every=None, graph_steps=50):
    solver = mw.Solver(model, damping=damping, graph_steps=graph_steps)
    state, control = model.state(), model.control()
    control.set_clamp_velocity("moving", (speed_m_s, 0.0, 0.0))
    dt = dt or 0.9 * solver.stable_dt_s
    rows = []
    every = every or steps
    for _ in range(steps // every):
        solver.advance(state, control, dt, every)
        m = solver.measure(state)
        rows.append((m.time_s * speed_m_s, m.clamp_force_N["moving"][0], m.clamp_force_N["fixed"][0]))
    return solver, state, np.array(rows), dt


def test_fixed_nodes_do_not_move_by_one_bit(make_strip):
    """Nodes of the fixed clamp keep their coordinates bit for bit through a loaded, breaking run."""
    model = make_strip(break_force=0.004)
    solver, state, _, _ = _pull(model, 0.5, 4000)
    fixed = model.clamp_nodes["fixed"]
    assert (state.bond_broken_step.numpy() >= 0).any()
    assert np.array_equal(state.node_pos.numpy()[fixed], model.film.node_pos_m[fixed])


def test_prescribed_clamp_lands_where_v_n_dt_says(make_strip):
    """After N steps the moving clamp is at X0 + v N dt (float64 state: no drift from round-off)."""
    model = make_strip(length_m=0.06)
    v, n = 2e-3, 3001  # slow clamp far from the origin: the float32 failure case
    solver, state, _, dt = _pull(model, v, n)
    moving = model.clamp_nodes["moving"]
    x = state.node_pos.numpy()[moving, 0]
    np.testing.assert_allclose(x, model.film.node_pos_m[moving, 0] + v * n * dt, rtol=1e-12)
    np.testing.assert_allclose(state.time_s, n * dt, rtol=1e-12)


def test_failure_mask_never_recovers(make_strip):
    """Once a bond breaks it stays broken with the same step, even after the strip is unloaded."""
    model = make_strip(break_force=0.01)
    solver = mw.Solver(model, damping=0.3)
    state, control = model.state(), model.control()
    dt = 0.9 * solver.stable_dt_s
    control.set_clamp_velocity("moving", (0.5, 0.0, 0.0))
    history = []
    for _ in range(30):
        solver.advance(state, control, dt, 200)
        history.append(state.bond_broken_step.numpy().copy())
    control.set_clamp_velocity("moving", (-0.5, 0.0, 0.0))  # unload
    for _ in range(30):
        solver.advance(state, control, dt, 200)
        history.append(state.bond_broken_step.numpy().copy())
    assert (history[-1] >= 0).sum() > 0
    for prev, cur in zip(history, history[1:]):
        was = prev >= 0
        assert np.all(cur[was] == prev[was])


def test_two_cpu_runs_are_bit_identical(make_strip):
    """Same inputs on CPU, stepped through different graph sizes and measure calls: identical bit for bit."""
    out = []
    for every, graph_steps in ((500, 50), (300, 7)):  # 10 x 50-step graphs vs 42 x 7-step graphs + 6 plain steps per call
        model = make_strip(break_force=0.006)
        _, state, rows, _ = _pull(model, 0.5, 3000, every=every, graph_steps=graph_steps)
        rows = rows[[i for i, t in enumerate(range(every, 3001, every)) if t % 1500 == 0]]  # rows at the common steps
        out.append((state.node_pos.numpy(), state.node_vel.numpy(), state.bond_broken_step.numpy(), rows))
    for a, b in zip(*out):
        assert np.array_equal(a, b)


def _two_node_model(k=10.0, compression=True):
    import trimesh

    # Two nodes bonded along x; a third far node closes a facet for mass, locked in place.
    mesh = trimesh.Trimesh(vertices=[[0, 0, 0], [1e-3, 0, 0], [0.5e-3, 1e-3, 0]], faces=[[0, 1, 2]], process=False)
    film = mw.film_from_mesh(mesh)
    b = mw.ModelBuilder(film, mw.FilmMaterial(), mw.ElasticBond(k, math.inf, compression))
    b.add_clamp("anchor", [2])
    model = b.finalize("cpu")
    return model


def test_undamped_spring_conserves_energy():
    """An undamped bonded pair oscillating over many periods keeps KE + EE within 1%."""
    model = _two_node_model()
    solver = mw.Solver(model, damping=0.0)
    state, control = model.state(), model.control()
    p = model.film.node_pos_m.copy()
    p[1, 0] += 2e-5  # stretch the x bond by 2%
    state.node_pos.assign(p)
    dt = 0.005 * solver.stable_dt_s  # symplectic Euler's bounded energy wobble ~ omega dt / 2 = 0.5%
    e0 = solver.measure(state)
    energies = []
    for _ in range(800):
        solver.advance(state, control, dt, 50)
        m = solver.measure(state)
        energies.append(m.kinetic_energy_J + m.elastic_energy_J)
    total0 = e0.kinetic_energy_J + e0.elastic_energy_J
    periods = 800 * 50 * dt / (2 * math.pi / math.sqrt(2 * 10.0 / model.node_mass_np.max()))
    assert periods > 20
    energies = np.array(energies)
    assert np.max(np.abs(energies - total0)) / total0 < 0.01
    drift = abs(energies[-100:].mean() - energies[:100].mean()) / total0
    assert drift < 0.002


def test_stable_limit_is_the_worst_stretch_eigenvalue(make_strip):
    """The limit is 2/sqrt(lambda_max) of M^-1/2 L M^-1/2 (L: the bonds' weighted Laplacian, fully locked nodes removed),
    computed here densely and independently; it is above the Gershgorin bound, and a strip stretched 150 % (bond
    tangents near k I) with a random perturbation keeps its energy at 0.98 x the limit, undamped."""
    model = make_strip(compression=True)
    film = model.film
    n = film.node_count
    lap = np.zeros((n, n))
    for (i, j), k in zip(film.bond_nodes, model.bond_stiffness_np):
        lap[i, i] += k
        lap[j, j] += k
        lap[i, j] -= k
        lap[j, i] -= k
    free = model.node_dof_locked_np != 0b111
    minv = 1.0 / np.sqrt(model.node_mass_np)
    a = (minv[:, None] * lap * minv[None, :])[free][:, free]
    expected = 2.0 / np.sqrt(np.linalg.eigvalsh(a).max())
    limit = model.stable_time_step()
    assert limit == pytest.approx(expected, rel=1e-5) and limit <= expected
    assert limit > 1.1 * model.stable_time_step_gershgorin()
    solver = mw.Solver(model, damping=0.0)
    state, control = model.state(), model.control()
    x0 = film.node_pos_m[:, 0].min()
    p = film.node_pos_m.copy()
    p[:, 0] = x0 + 2.5 * (p[:, 0] - x0)  # every bond along x stretched 150 %
    rng = np.random.default_rng(1)
    p += rng.normal(scale=1e-7, size=p.shape) * (model.node_dof_locked_np == 0)[:, None]
    state.node_pos.assign(p)
    e0 = solver.measure(state).elastic_energy_J
    solver.last_dt_s = 0.98 * limit
    for _ in range(40):
        solver.advance(state, control, 0.98 * limit, 100)
        m = solver.measure(state)
        assert abs(m.kinetic_energy_J + m.elastic_energy_J - e0) < 0.1 * e0  # symplectic: bounded, no growth


def test_stable_limit_is_safe_tight_and_enforced(make_strip, truss):
    """The reported dt limit is below the exact 2/omega_max at rest (eigen solve) but within 1.3x of it; above it is refused."""
    model = make_strip(compression=True)
    limit = model.stable_time_step()
    with pytest.raises(mw.InputError, match="dt_s"):
        model.check_time_step(1.01 * limit)
    model.check_time_step(0.99 * limit)
    # Exact omega_max of the free in-plane DOFs: K from the bonds, M lumped.
    film = model.film
    n = film.node_count
    K = truss.stiffness(film.node_pos_m, film.bond_nodes, 43.3).toarray()
    free = np.repeat(model.node_dof_locked_np == 0, 2)
    minv = np.repeat(1.0 / np.sqrt(model.node_mass_np), 2)
    A = (minv[:, None] * K * minv[None, :])[free][:, free]
    exact = 2.0 / np.sqrt(np.linalg.eigvalsh(A).max())
    assert limit <= exact < 1.3 * limit

    def amplitude(dt):
        solver = mw.Solver(model, damping=0.0, enforce_stable_dt=False)
        state, control = model.state(), model.control()
        rng = np.random.default_rng(0)
        p = film.node_pos_m + rng.normal(scale=1e-8, size=(n, 3)) * (model.node_dof_locked_np == 0)[:, None]
        p[:, 2] = 0.0
        state.node_pos.assign(p)
        solver.advance(state, control, dt, 2000)
        return np.abs(state.node_pos.numpy() - film.node_pos_m).max()

    assert amplitude(0.99 * exact) < 1e-6
    grown = amplitude(1.05 * exact)
    assert not np.isfinite(grown) or grown > 1e-3


def test_divergence_is_detected_with_step(make_strip):
    """A run far above the stable step stops with a DivergenceError that names the step."""
    model = make_strip()
    solver = mw.Solver(model, damping=0.0)
    state, control = model.state(), model.control()
    control.set_clamp_velocity("moving", (0.5, 0.0, 0.0))
    with pytest.raises(mw.InputError, match="stable limit"):
        solver.advance(state, control, 5.0 * solver.stable_dt_s, 100)
    solver.enforce_stable_dt = False
    with pytest.raises(mw.DivergenceError, match="diverged") as info:
        for _ in range(100):
            solver.advance(state, control, 5.0 * solver.stable_dt_s, 100)
            solver.measure(state)
    assert info.value.step > 0


def _static_stiffness(truss, film, k, fixed, moving):
    """Independent static solve: clamps fixed in-plane, unit pull of the moving clamp along x."""
    K = truss.stiffness(film.node_pos_m, film.bond_nodes, k)
    n = film.node_count
    pres = np.zeros(2 * n, bool)
    for nodes in (fixed, moving):
        pres[2 * nodes] = pres[2 * nodes + 1] = True
    val = np.zeros(2 * n)
    val[2 * moving] = 1.0
    _, f = truss.solve(K, pres, val)
    return f[2 * moving].sum()


@pytest.mark.parametrize("topology", ["symmetric", "asymmetric"])
def test_small_strain_stiffness_matches_static_solve(make_strip, truss, topology):
    """Paper strip (20 x 60 mm, u = 1 mm, k = 43.3 N/m), compression bonds: slow pull slope = static solve within 1%."""
    model = make_strip(width_m=0.02, length_m=0.06, topology=topology, compression=True)
    v = 0.0085
    _, _, rows, dt = _pull(model, v, 8000, damping=0.3, every=400)
    half = rows[len(rows) // 2 :]
    slope = np.polyfit(half[:, 0], half[:, 1], 1)[0]
    static = _static_stiffness(truss, model.film, 43.3, model.clamp_nodes["fixed"], model.clamp_nodes["moving"])
    assert rows[-1, 0] / 0.06 < 0.01  # small strain
    assert abs(slope / static - 1.0) < 0.01
    # forces balance between the clamps in the quasi-static pull (on average over the elastic waves)
    np.testing.assert_allclose(half[:, 1].mean(), -half[:, 2].mean(), rtol=0.01)


def test_tension_only_strip_is_softer_and_narrows(make_strip):
    """Tension-only bonds: the same strip is softer (transverse bonds slack) and narrows more than with compression."""
    res = {}
    for comp in (True, False):
        model = make_strip(width_m=0.02, length_m=0.06, compression=comp)
        _, state, rows, _ = _pull(model, 0.01, 8000, damping=0.3, every=400)
        half = rows[len(rows) // 2 :]
        mid = model.film.nodes_in_box(lo=(0.03, None, None), hi=(0.03, None, None))
        y = state.node_pos.numpy()[mid, 1]
        res[comp] = (np.polyfit(half[:, 0], half[:, 1], 1)[0], (y.max() - y.min()) / 0.02)
    assert res[False][0] < 0.9 * res[True][0]
    assert res[False][1] < res[True][1]
    # free-edge predictions bracket the clamped measurements from below
    assert res[True][0] > mw.strip_stiffness(43.3, 1e-3, 0.02, 0.06, "symmetric", True)
    assert res[False][0] > mw.strip_stiffness(43.3, 1e-3, 0.02, 0.06, "symmetric", False)


def test_measure_clamp_forces_balance_and_energy(make_strip):
    """In a static stretched state the clamp forces are equal and opposite and EE = 0.5 sum k s^2."""
    model = make_strip(compression=True)
    solver = mw.Solver(model)
    state = model.state()
    p = model.film.node_pos_m.copy()
    p[:, 0] *= 1.01
    state.node_pos.assign(p)
    m = solver.measure(state)
    assert m.clamp_force_N["moving"][0] > 0.1 * 43.3 * 0.01 * 1e-3  # the stretched strip does pull (0 == -0 would pass below)
    np.testing.assert_allclose(m.clamp_force_N["fixed"], -m.clamp_force_N["moving"], rtol=1e-9, atol=1e-15)
    s = model.film.bond_length_m * 0.0
    d = p[model.film.bond_nodes[:, 1]] - p[model.film.bond_nodes[:, 0]]
    s = np.linalg.norm(d, axis=1) - model.film.bond_length_m
    np.testing.assert_allclose(m.elastic_energy_J, 0.5 * np.sum(43.3 * s * s), rtol=1e-10)


def test_stable_limit_of_a_big_film_is_safe_and_within_2e4_of_the_exact_one(make_strip, monkeypatch):
    """Films above LANCZOS_TIGHT_MAX_NODES get a loose Lanczos (random start, tol 1e-4) raised by a margin: still below the
    exact limit (dense eigen solve), and within 2e-4 of it. The strip is sent down that path by lowering the threshold."""
    import mulchwarp.model as model_module

    monkeypatch.setattr(model_module, "LANCZOS_TIGHT_MAX_NODES", 64)
    model = make_strip(compression=True)
    free, a = model._stiffness_operator()
    assert a.shape[0] > 64
    exact = 2.0 / np.sqrt(np.linalg.eigvalsh(a.toarray()).max())
    limit = model.stable_time_step()
    assert limit <= exact and limit == pytest.approx(exact, rel=2e-4)


def test_round_up_bits_is_the_next_number_of_that_many_bits():
    """round_up_bits against exact rationals: the least number >= x with at most that many significant bits."""
    from fractions import Fraction

    from mulchwarp.model import round_up_bits

    rng = np.random.default_rng(7)
    xs = np.concatenate([rng.uniform(0.5, 1.0, 300) * 2.0 ** rng.integers(-60, 60, 300), [1.0, 0.75, 2.0**40 + 1.0]])
    for x in map(float, xs):
        for bits in (1, 5, 20):
            got = Fraction(round_up_bits(x, bits))
            e = math.frexp(x)[1]  # x in [2^(e-1), 2^e)
            quantum = Fraction(2) ** (e - bits)
            assert got >= x and got - Fraction(x) < quantum and (got / quantum).denominator == 1


_STEPS = ("from mulchwarp.protocols import puncture, tensile; "
          "print(*(m.build().model.stable_time_step().hex() for m in (tensile, puncture)))")  # fmt: skip


def test_the_stable_step_is_the_same_under_every_openblas_kernel(under_openblas_kernels):
    """The step's eigenvalue (LAPACK / ARPACK on OpenBLAS) differs in its last bits with the CPU kernels OpenBLAS picks;
    rounded up to 20 bits it does not: the tensile strip's and the puncture film's steps are the same bits under two kernel
    sets any x86-64 CPU of the last decade runs, forced by OPENBLAS_CORETYPE (their raw steps differ: docs/physics.md)."""
    got = {core: words[-2:] for core, words in under_openblas_kernels(_STEPS).items()}
    assert got["Nehalem"] == got["Sandybridge"]
