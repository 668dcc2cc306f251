"""Kernels against NumPy references on seeded random inputs, and their exact invariants."""

import numpy as np
import pytest
import warp as wp

from mulchwarp import kernels


def _random_bonds(rng, n_nodes=40, n_bonds=120):
    pos = rng.uniform(-1e-3, 1e-3, (n_nodes, 3))
    i = rng.integers(0, n_nodes, n_bonds)
    j = (i + rng.integers(1, n_nodes, n_bonds)) % n_nodes
    bonds = np.stack([i, j], 1).astype(np.int32)
    length = np.linalg.norm(pos[j] - pos[i], axis=1)
    rest = length * rng.uniform(0.8, 1.2, n_bonds)  # about half stretched, half compressed
    k = rng.uniform(10.0, 60.0, n_bonds)
    fmax = np.full(n_bonds, np.inf)
    broken = np.where(rng.uniform(size=n_bonds) < 0.2, 3, -1).astype(np.int32)
    return pos, bonds, rest, k, fmax, broken


def _launch_elastic(pos, bonds, rest, k, fmax, broken, compression, step=7, mode=1):
    d = "cpu"
    n, b = pos.shape[0], bonds.shape[0]
    out_broken = wp.zeros(b, dtype=wp.int64, device=d)
    out_ff = wp.zeros(b, dtype=wp.float64, device=d)
    force = wp.zeros(n, dtype=wp.vec3d, device=d)
    energy = wp.zeros(1, dtype=wp.float64, device=d)
    wp.launch(
        kernels.bond_forces_elastic,
        dim=b,
        inputs=[wp.array(bonds, dtype=wp.vec2i, device=d), wp.array(np.stack([rest, k, fmax], 1), dtype=wp.vec3d, device=d),
                int(compression), mode,
                wp.array(pos, dtype=wp.vec3d, device=d), wp.array([step], dtype=wp.int64, device=d),
                wp.array(broken, dtype=wp.int64, device=d), wp.zeros(b, dtype=wp.float64, device=d)],
        outputs=[out_broken, out_ff, force, energy],
        device=d,
    )  # fmt: skip
    _launch_elastic.energy = float(energy.numpy()[0])
    return force.numpy(), out_broken.numpy(), out_ff.numpy()


def _numpy_elastic(pos, bonds, rest, k, broken, compression):
    f = np.zeros_like(pos)
    for b, (i, j) in enumerate(bonds):
        if broken[b] >= 0:
            continue
        d = pos[j] - pos[i]
        L = np.linalg.norm(d)
        s = L - rest[b]
        if s <= 0 and not compression:
            continue
        fv = k[b] * s * d / L
        f[i] += fv
        f[j] -= fv
    return f


@pytest.mark.parametrize("compression", [False, True])
def test_bond_forces_match_numpy(compression):
    """The elastic bond kernel equals a NumPy loop of Eq. (1) on random bonds, both compression modes."""
    rng = np.random.default_rng(1)
    pos, bonds, rest, k, fmax, broken = _random_bonds(rng)
    got, _, _ = _launch_elastic(pos, bonds, rest, k, fmax, broken, compression)
    ref = _numpy_elastic(pos, bonds, rest, k, broken, compression)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-12)


def test_broken_and_compressed_bonds_give_exactly_zero_force():
    """All bonds broken, or all compressed with tension-only bonds: every node force is exactly 0.0."""
    rng = np.random.default_rng(2)
    pos, bonds, rest, k, fmax, broken = _random_bonds(rng)
    got, _, _ = _launch_elastic(pos, bonds, rest, k, fmax, np.zeros_like(broken), compression=True)
    assert np.all(got == 0.0)
    length = np.linalg.norm(pos[bonds[:, 1]] - pos[bonds[:, 0]], axis=1)
    got, _, _ = _launch_elastic(pos, bonds, length * 1.01, k, fmax, np.full_like(broken, -1), compression=False)
    assert np.all(got == 0.0)


def test_internal_forces_sum_to_zero():
    """Bond forces are internal: their sum over all nodes vanishes (to round-off)."""
    rng = np.random.default_rng(3)
    pos, bonds, rest, k, fmax, broken = _random_bonds(rng)
    got, _, _ = _launch_elastic(pos, bonds, rest, k, fmax, broken, compression=True)
    scale = np.abs(got).max()
    assert scale > 0
    np.testing.assert_allclose(got.sum(axis=0), 0.0, atol=1e-12 * scale * len(bonds))


def test_failure_sets_mask_step_and_force():
    """A bond above F_max breaks at the current step, records its force, contributes nothing."""
    rng = np.random.default_rng(4)
    pos, bonds, rest, k, _, _ = _random_bonds(rng)
    length = np.linalg.norm(pos[bonds[:, 1]] - pos[bonds[:, 0]], axis=1)
    rest = length * 0.9
    force_mag = k * (length - rest)
    fmax = force_mag * np.where(np.arange(len(bonds)) % 2 == 0, 0.5, 2.0)  # even bonds overloaded
    intact = np.full(len(bonds), -1, dtype=np.int32)
    got, out_broken, out_ff = _launch_elastic(pos, bonds, rest, k, fmax, intact, compression=False, step=11)
    even = np.arange(len(bonds)) % 2 == 0
    assert np.all(out_broken[even] == 11) and np.all(out_broken[~even] == -1)
    np.testing.assert_allclose(out_ff[even], force_mag[even], rtol=1e-12)
    assert np.all(out_ff[~even] == 0.0)
    ref = _numpy_elastic(pos, bonds, rest, k, out_broken, compression=False)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-12)


def test_measure_mode_does_not_break_bonds():
    """update_failure = 0 computes forces but writes no failure record."""
    rng = np.random.default_rng(5)
    pos, bonds, rest, k, _, _ = _random_bonds(rng)
    fmax = np.full(len(bonds), 1e-30)
    _, out_broken, _ = _launch_elastic(pos, bonds, rest * 0.5, k, fmax, np.full(len(bonds), -1, np.int64), False, mode=0)
    assert np.all(out_broken == 0)  # untouched output buffer


def _integrate_numpy(pos, vel, force, inv_mass, locked, drive, damping, dt, gravity, in_contact=None):
    pos, vel = pos.copy(), vel.copy()
    for i in range(pos.shape[0]):
        alpha = 0.0 if in_contact is not None and in_contact[i] else damping  # a body drives a node in contact
        for a in range(3):
            if (locked[i] >> a) & 1:
                vel[i, a] = drive[i, a]
                pos[i, a] += dt * drive[i, a]
            else:
                f = force[i, a] + gravity[a] / inv_mass[i]
                if vel[i, a] != 0:
                    f -= alpha * abs(f) * np.sign(vel[i, a])
                vel[i, a] += dt * f * inv_mass[i]
                pos[i, a] += dt * vel[i, a]
    return pos, vel


def test_integrate_matches_numpy_and_clears_forces():
    """Semi-implicit Euler with Cundall damping and DOF masks equals a NumPy loop (no damping on nodes a body held in the
    last contact stage; a node whose soil contacts need more mass than it has, contact mass / budget, integrates with
    that mass); forces and contact masses are cleared."""
    rng = np.random.default_rng(6)
    n, d = 64, "cpu"
    pos = rng.normal(size=(n, 3)) * 1e-2
    vel = rng.normal(size=(n, 3)) * 1e-2
    vel[::5] = 0.0
    force = rng.normal(size=(n, 3)) * 1e-3
    inv_mass = 1.0 / rng.uniform(1e-9, 5e-9, n)
    locked = rng.integers(0, 8, n).astype(np.int32)
    drive = rng.normal(size=(n, 3)) * 1e-2 * (rng.uniform(size=(n, 1)) < 0.5)
    dt, damping, gravity = 1e-6, 0.3, (0.0, 0.0, 0.0)  # gravity is a force term now (test_engine)
    contact_body = np.where(rng.uniform(size=n) < 0.3, rng.integers(0, 3, n), -1).astype(np.int32)
    budget = 2.7
    # half the nodes in soil contact: some needing less than their mass (unchanged), some more (heavier)
    contact_mass = np.where(rng.uniform(size=n) < 0.5, budget * rng.uniform(0.1, 3.0, n) / inv_mass, 0.0)
    cm_arr = wp.array(contact_mass, dtype=wp.float64, device=d)
    stats = wp.zeros(2, dtype=wp.float64, device=d)
    out_pos = wp.zeros(n, dtype=wp.vec3d, device=d)
    out_vel = wp.zeros(n, dtype=wp.vec3d, device=d)
    f_arr = wp.array(force, dtype=wp.vec3d, device=d)
    step_out = wp.zeros(1, dtype=wp.int64, device=d)
    time_out = wp.zeros(1, dtype=wp.float64, device=d)
    wp.launch(
        kernels.node_integrate,
        dim=n,
        inputs=[wp.array(inv_mass, dtype=wp.float64, device=d), wp.array(locked, dtype=wp.int32, device=d),
                wp.float64(damping), wp.float64(dt), wp.array(drive, dtype=wp.vec3d, device=d),
                wp.array(pos, dtype=wp.vec3d, device=d), wp.array(vel, dtype=wp.vec3d, device=d),
                wp.array([4], dtype=wp.int64, device=d), wp.array([0.5], dtype=wp.float64, device=d), f_arr,
                wp.array(contact_body, dtype=wp.int32, device=d), cm_arr, wp.float64(budget), stats, wp.int64(1), wp.float64(dt)],
        outputs=[out_pos, out_vel, step_out, time_out],
        device=d,
    )  # fmt: skip
    stable_mass = np.maximum(1.0 / inv_mass, contact_mass / budget)
    assert np.sum(stable_mass > 1.0 / inv_mass) > 10 and np.sum((contact_mass > 0) & (stable_mass == 1.0 / inv_mass)) > 3
    ref_pos, ref_vel = _integrate_numpy(pos, vel, force, 1.0 / stable_mass, locked, drive, damping, dt, gravity, in_contact=contact_body >= 0)
    np.testing.assert_allclose(out_vel.numpy(), ref_vel, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out_pos.numpy(), ref_pos, rtol=1e-12, atol=1e-15)
    assert np.all(f_arr.numpy() == 0.0) and np.all(cm_arr.numpy() == 0.0)
    heavier = stable_mass > 1.0 / inv_mass
    assert stats.numpy()[0] == heavier.sum() and stats.numpy()[1] == pytest.approx((stable_mass * inv_mass).max(), rel=1e-12)
    assert step_out.numpy()[0] == 5 and time_out.numpy()[0] == 0.5 + dt


def test_strain_kernel_and_measure_mode_energy():
    """bond_strain gives (d - L0)/L0 for every bond; measure mode adds 0.5 k s^2 over loaded intact bonds, a step adds none."""
    rng = np.random.default_rng(7)
    pos, bonds, rest, k, fmax, broken = _random_bonds(rng)
    d = "cpu"
    strain = wp.zeros(len(bonds), dtype=wp.float32, device=d)
    wp.launch(kernels.bond_strain, dim=len(bonds),
              inputs=[wp.array(bonds, dtype=wp.vec2i, device=d), wp.array(rest, dtype=wp.float64, device=d), wp.array(pos, dtype=wp.vec3d, device=d)],
              outputs=[strain], device=d)  # fmt: skip
    length = np.linalg.norm(pos[bonds[:, 1]] - pos[bonds[:, 0]], axis=1)
    np.testing.assert_allclose(strain.numpy(), (length - rest) / rest, rtol=1e-6)
    s = length - rest
    ref = 0.5 * np.sum(k * s * s * ((s > 0) & (broken < 0)))
    _launch_elastic(pos, bonds, rest, k, fmax, broken, False, mode=0)
    np.testing.assert_allclose(_launch_elastic.energy, ref, rtol=1e-12)
    assert ref > 0
    _launch_elastic(pos, bonds, rest, k, fmax, broken, False, mode=1)
    assert _launch_elastic.energy == 0.0


def test_kernels_compile_for_cuda(tmp_path):
    """Every kernel module (film, bonds, contact, soil) compiles for an H100 (sm_90) through NVRTC, without a GPU."""
    import importlib
    import pkgutil

    from mulchwarp import kernels as k

    try:  # Warp >= 1.10 keeps its runtime in warp._src
        from warp._src.context import runtime
    except ImportError:  # pragma: no cover - older Warp
        from warp.context import runtime
    if 90 not in (getattr(runtime, "nvrtc_supported_archs", None) or ()):  # pragma: no cover - a Warp build without NVRTC
        pytest.skip("this Warp build has no CUDA compiler for sm_90")
    names = sorted(m.name for m in pkgutil.iter_modules(k.__path__))
    assert {"bonds", "contact", "nodes", "soil"} <= set(names)
    for name in names:  # a compile error fails the test (NVRTC's message names the module)
        files = wp.compile_aot_module(importlib.import_module(f"mulchwarp.kernels.{name}"), arch=90, module_dir=tmp_path, use_ptx=True)
        assert files and all(p.stat().st_size > 0 for p in files), name


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA device")
def test_cuda_run_matches_cpu(make_strip):
    """The same pull on cuda:0 and cpu agrees (float64, to round-off of the atomics' order)."""
    import mulchwarp as mw

    out = {}
    for device in ("cpu", "cuda:0"):
        model = make_strip(device=device)  # unbreakable: a round-off difference cannot flip a break
        solver = mw.Solver(model, damping=0.2)
        state, control = model.state(), model.control()
        control.set_clamp_velocity("moving", (0.2, 0.0, 0.0))
        solver.advance(state, control, 0.9 * solver.stable_dt_s, 2000)
        out[device] = (state.node_pos.numpy(), solver.measure(state).clamp_force_N["moving"])
    np.testing.assert_allclose(out["cuda:0"][0], out["cpu"][0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out["cuda:0"][1], out["cpu"][1], rtol=1e-6)


@wp.kernel
def _hertz_mindlin_batch(
    overlap: wp.array(dtype=wp.float64),
    n: wp.array(dtype=wp.vec3d),
    v_rel: wp.array(dtype=wp.vec3d),
    w_rel: wp.array(dtype=wp.vec3d),
    hist_t: wp.array(dtype=wp.vec3d),
    hist_r: wp.array(dtype=wp.vec3d),
    pair: kernels.soil.ContactPair,
    r_eff: wp.float64,
    m_eff: wp.float64,
    dt: wp.float64,
    out_f: wp.array(dtype=wp.vec3d),
    out_tr: wp.array(dtype=wp.vec3d),
    out_ht: wp.array(dtype=wp.vec3d),
    out_hr: wp.array(dtype=wp.vec3d),
    out_fe: wp.array(dtype=wp.float64),
):
    i = wp.tid()
    f, tr, ht, hr, fe = kernels.soil.hertz_mindlin(overlap[i], n[i], v_rel[i], w_rel[i], r_eff, m_eff, pair, hist_t[i], hist_r[i], dt)
    out_f[i] = f
    out_tr[i] = tr
    out_ht[i] = ht
    out_hr[i] = hr
    out_fe[i] = fe


def _numpy_hertz_mindlin(d, n, v, w, ht0, hr0, e_star, g_star, gamma, mu, mu_r, k_c, R, m, dt):
    """The law of kernels/soil.py's docstring, written out in NumPy for a batch of contacts."""

    def dot(a, b):
        return np.sum(a * b, axis=1, keepdims=True)

    def turned(h):  # into the plane normal to n, keeping its length
        t = h - n * dot(h, n)
        lt, lh = np.linalg.norm(t, axis=1, keepdims=True), np.linalg.norm(h, axis=1, keepdims=True)
        return np.where(lt > 0, t * lh / np.where(lt > 0, lt, 1.0), 0.0)

    d = d[:, None]
    sq = np.sqrt(R * d)
    s_n, s_t = 2.0 * e_star * sq, 8.0 * g_star * sq
    fn_el = 4.0 / 3.0 * e_star * sq * d
    vn = dot(v, n)
    fn = np.maximum(fn_el - gamma * np.sqrt(s_n * m) * vn, 0.0)
    vt = v - n * vn
    ht = turned(ht0) + vt * dt
    f_spring = -s_t * ht
    ft = f_spring - gamma * np.sqrt(s_t * m) * vt
    limit = mu * fn
    ls, lf = np.linalg.norm(f_spring, axis=1, keepdims=True), np.linalg.norm(ft, axis=1, keepdims=True)
    sliding = ls > limit
    ht = np.where(sliding, ht * limit / np.where(ls > 0, ls, 1.0), ht)
    ft = np.where(sliding, -s_t * ht, np.where(lf > limit, ft * limit / np.where(lf > 0, lf, 1.0), ft))
    wr = w - n * dot(w, n)
    hr = turned(hr0) - wr * s_t * R * R * dt
    m_lim = mu_r * R * fn_el
    lr = np.linalg.norm(hr, axis=1, keepdims=True)
    hr = np.where(lr > m_lim, hr * m_lim / np.where(lr > 0, lr, 1.0), hr)
    force = n * (fn - k_c * np.pi * R * d) + ft
    cases = {"sliding": sliding[:, 0], "damping capped": (~sliding & (lf > limit))[:, 0], "rolling capped": (lr > m_lim)[:, 0],
             "no normal force": (fn == 0)[:, 0]}  # fmt: skip
    return force, hr, ht, hr, fn_el[:, 0], cases


def test_hertz_mindlin_matches_numpy_in_every_regime():
    """The contact law against NumPy on random contacts that stick, slide, hit the damping's Coulomb cap, roll at the
    rolling cap, separate fast (no normal force), and start with no history or one along the normal."""
    rng = np.random.default_rng(11)
    count = 4000
    e_star, g_star, gamma, mu, mu_r, k_c = 5.5e6, 2.1e6, 0.9, 0.5, 0.1, 2.0e3
    R, m, dt = 7.5e-4, 1.9e-5, 2e-5
    n = rng.normal(size=(count, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = 10.0 ** rng.uniform(-7.0, -4.0, count)
    v = rng.normal(size=(count, 3)) * 10.0 ** rng.uniform(-5.0, 0.0, (count, 1))
    w = rng.normal(size=(count, 3)) * 10.0 ** rng.uniform(-3.0, 2.0, (count, 1))
    ht0 = rng.normal(size=(count, 3)) * 10.0 ** rng.uniform(-9.0, -4.0, (count, 1))
    hr0 = rng.normal(size=(count, 3)) * 10.0 ** rng.uniform(-12.0, -6.0, (count, 1))
    ht0[::7] = 0.0  # a fresh contact
    hr0[::5] = 0.0
    ht0[3::11] = n[3::11] * 1e-6  # a history along the normal turns into nothing
    pair = kernels.soil.contact_pair(e_star, g_star, gamma, mu, mu_r, k_c)

    def arr(a, dtype=wp.vec3d):
        return wp.array(a, dtype=dtype, device="cpu")

    outs = [wp.zeros(count, dtype=wp.vec3d, device="cpu") for _ in range(4)] + [wp.zeros(count, dtype=wp.float64, device="cpu")]
    wp.launch(_hertz_mindlin_batch, dim=count, inputs=[arr(d, wp.float64), arr(n), arr(v), arr(w), arr(ht0), arr(hr0), pair, R, m, dt],
              outputs=outs, device="cpu")  # fmt: skip
    *expect, cases = _numpy_hertz_mindlin(d, n, v, w, ht0, hr0, e_star, g_star, gamma, mu, mu_r, k_c, R, m, dt)
    for name, hit in cases.items():  # every regime is sampled, and not only that one
        assert 50 < hit.sum() < count - 50, name
    for name, got, want in zip(["force", "rolling torque", "tangential history", "rolling history", "elastic normal force"], outs, expect):
        got = got.numpy()
        scale = np.max(np.abs(want), axis=-1) if want.ndim == 2 else np.abs(want)  # each contact's own size
        err = np.max(np.abs(got - want), axis=-1) if want.ndim == 2 else np.abs(got - want)
        assert np.all(err <= 1e-12 * scale + 1e-300), (name, np.max(err / np.maximum(scale, 1e-300)))
