"""Soil DEM: Hertz-Mindlin contacts against their closed-form solutions, invariants, film and body coupling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mulchwarp import FilmMaterial, InputError, ModelBuilder, Solver, rectangle_film
from mulchwarp.laws import ElasticBond
from mulchwarp.soil import (
    STEEL,
    ContactPair,
    ElasticSolid,
    Soil,
    SoilMaterial,
    damping_from_restitution,
    effective_moduli,
    hertz_contact_time_s,
)

R = 1.5e-3
G = 9.81


def _soil_model(soil, ground=False, film=None, material=None, law=None, clamp=None):
    b = ModelBuilder(film, material, law)
    b.add_soil(soil)
    if ground:
        b.add_ground(0.0)
    if clamp is not None:
        b.add_clamp("edge", clamp)
    return b.finalize("cpu")


def _head_on(e: float, speed: float = 0.5):
    """Two equal spheres approaching at ``speed``: (rebound / impact speed, contact duration [s], model)."""
    soil = Soil(np.array([[0.0, 0.0, 0.0], [2 * R + 2e-6, 0.0, 0.0]]), R, soil_soil=ContactPair(restitution=e, friction=0.5),
                velocities_m_s=np.array([[speed / 2, 0, 0], [-speed / 2, 0, 0]]))  # fmt: skip
    model = _soil_model(soil)
    solver = Solver(model)
    state, control = model.state(), model.control()
    dt = model.stable_time_step() / 20
    t_start = t_end = None
    for _ in range(200_000):
        solver.step(state, state, control, dt=dt)
        x = state.soil_pos.numpy()
        gap = np.linalg.norm(x[1] - x[0]) - 2 * R
        if gap < 0 and t_start is None:
            t_start = state.time_s
        if t_start is not None and gap >= 0:
            t_end = state.time_s
            break
    v = state.soil_vel.numpy()
    return (v[1, 0] - v[0, 0]) / speed, t_end - t_start, soil


@pytest.mark.parametrize("e", [0.3, 0.5, 0.8])
def test_head_on_rebound_speed_ratio_is_the_restitution(e):
    ratio, duration, soil = _head_on(e)
    assert ratio == pytest.approx(e, rel=0.01)
    # damping lengthens the contact (YADE's Hertz-Mindlin: +9-10 % at e = 0.5)
    e_star, _ = effective_moduli(soil.material, soil.material)
    assert duration > 1.02 * hertz_contact_time_s(soil.mass_kg[0] / 2, R / 2, e_star, 0.5)


def test_undamped_impact_lasts_the_hertz_contact_time():
    ratio, duration, soil = _head_on(1.0)
    e_star, _ = effective_moduli(soil.material, soil.material)
    assert ratio == pytest.approx(1.0, rel=1e-3)
    assert duration == pytest.approx(hertz_contact_time_s(soil.mass_kg[0] / 2, R / 2, e_star, 0.5), rel=0.03)


def test_the_damping_solve_is_kept_in_the_cache_folder_with_the_same_bits(tmp_path, monkeypatch):
    """damping_from_restitution keeps its ~1.6 s solve in MULCHWARP_CACHE_DIR: a rerun reads the same float back;
    a file from other solving code, or a broken one, is solved again and rewritten."""
    import json

    from mulchwarp import soil as soil_mod

    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(tmp_path))
    path = tmp_path / "restitution_damping.json"
    e = 0.37
    solved = soil_mod._solve_damping(e)
    damping_from_restitution.cache_clear()
    assert damping_from_restitution(e) == solved and path.exists()
    table = json.loads(path.read_text())
    assert table["gamma"][repr(e)] == solved and table["code"] == soil_mod._damping_code_hash()
    # the file is what a new process reads: a value planted under the same code key comes back as it is
    table["gamma"][repr(e)] = 1.25
    path.write_text(json.dumps(table))
    damping_from_restitution.cache_clear()
    assert damping_from_restitution(e) == 1.25
    # under another code key (the solve changed), or broken, it is not used
    for text in (json.dumps({**table, "code": "other"}), "{not json", "[]"):
        path.write_text(text)
        damping_from_restitution.cache_clear()
        assert damping_from_restitution(e) == solved
        assert json.loads(path.read_text())["gamma"] == {repr(e): solved}
    damping_from_restitution.cache_clear()


def test_restitution_inversion_differs_from_the_linear_formula():
    # gamma for Hertz is not the linear spring-dashpot's 2 sqrt(5/6) |ln e| / sqrt(ln^2 e + pi^2): EDEM's form is ~16 % low at e = 0.5
    edem = 2 * math.sqrt(5 / 6) * -math.log(0.5) / math.sqrt(math.log(0.5) ** 2 + math.pi**2)
    assert damping_from_restitution(0.5) > 1.1 * edem
    assert damping_from_restitution(1.0) == 0.0
    assert damping_from_restitution(0.2) > damping_from_restitution(0.5) > damping_from_restitution(0.9)


def _on_plane(theta_deg, mu, mu_r, v0=0.0, t_s=0.2, e=0.3, frames=10):
    """A sphere on the ground, gravity tilted by theta: (times, x, vx, solver, state, soil)."""
    th = math.radians(theta_deg)
    soil = Soil(np.array([[0.0, 0.0, R]]), R, soil_body=ContactPair(restitution=e, friction=mu, rolling_friction=mu_r),
                velocities_m_s=np.array([[v0, 0.0, 0.0]]))  # fmt: skip
    model = _soil_model(soil, ground=True)
    solver = Solver(model, gravity_m_s2=(G * math.sin(th), 0.0, -G * math.cos(th)))
    state, control = model.state(), model.control()
    state.soil_omega.assign(np.array([[0.0, v0 / R, 0.0]]))
    t, x, v = _sampled_motion(solver, state, control, 0, 0, t_s, frames)
    return t, x, v, solver, state, soil


def _sampled_motion(solver, state, control, particle: int, axis: int, t_s: float, frames: int = 10):
    """Advance ``t_s`` at the model's stable step in ``frames`` chunks: (times, positions, velocities) of one
    particle along ``axis`` after each chunk."""
    dt = solver.model.stable_time_step()
    n = int(t_s / dt) // frames
    t, x, v = [], [], []
    for _ in range(frames):
        solver.advance(state, control, dt, n)
        t.append(state.time_s)
        x.append(state.soil_pos.numpy()[particle, axis])
        v.append(state.soil_vel.numpy()[particle, axis])
    return np.array(t), np.array(x), np.array(v)


def test_sphere_rests_at_the_hertz_overlap_of_its_weight_and_the_ground_carries_it():
    _, _, _, solver, state, soil = _on_plane(0.0, 0.5, 0.0, e=0.1)
    e_star, _ = effective_moduli(soil.material, STEEL)
    weight = soil.mass_kg[0] * G
    overlap = (weight / (4.0 / 3.0 * e_star * math.sqrt(R))) ** (2.0 / 3.0)
    assert R - state.soil_pos.numpy()[0, 2] == pytest.approx(overlap, rel=0.01)
    meas = solver.measure(state, solver.model.control())
    assert meas.soil["body_force_N"]["ground"][2] == pytest.approx(-weight, rel=0.01)


def test_a_static_contact_force_is_hertz_to_rounding():
    # two spheres at rest pressed together (no damping, no history) and one on the ground: the kernel's normal
    # force is 4/3 E* sqrt(R*) d^1.5 to the last bits (a float32 constant in a float64 kernel is 3e-8 off)
    d_pair, d_ground = 20e-6, 13e-6
    pos = np.array([[0.0, 0.0, R - d_ground], [0.0, 0.0, 3 * R - d_ground - d_pair]])  # stacked on the ground
    soil = Soil(pos, R, soil_soil=ContactPair(restitution=0.5, friction=0.5),
                soil_body=ContactPair(restitution=0.5, friction=0.5))  # fmt: skip
    model = _soil_model(soil, ground=True)
    solver = Solver(model, gravity_m_s2=(0.0, 0.0, 0.0))
    state = model.state()
    solver.step(state, state, model.control(), dt=1e-9)  # the forces of the start positions (all at rest)
    f = state.soil_force.numpy()
    e_ss, _ = effective_moduli(soil.material, soil.material)
    e_sb, _ = effective_moduli(soil.material, STEEL)
    pair = 4.0 / 3.0 * e_ss * math.sqrt(R / 2) * d_pair**1.5
    ground = 4.0 / 3.0 * e_sb * math.sqrt(R) * d_ground**1.5
    assert f[1, 2] == pytest.approx(pair, rel=1e-13)
    assert f[0, 2] == pytest.approx(ground - pair, rel=1e-13)


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_a_stiffer_tool_pair_gives_the_hertz_impact_overlap_of_its_scaled_modulus(scale):
    # a sphere hits the ground (a body) at v, elastically: the deepest overlap is (15 m v^2 / (16 E* sqrt(R)))^(2/5) with E* x scale
    v = 1.4
    soil = Soil(np.array([[0.0, 0.0, R + 1e-6]]), R, soil_body=ContactPair(restitution=1.0, friction=0.0, stiffness_scale=scale),
                velocities_m_s=np.array([[0.0, 0.0, -v]]))  # fmt: skip
    model = _soil_model(soil, ground=True)
    solver, state, control = Solver(model), model.state(), model.control()
    e_star, _ = effective_moduli(soil.material, STEEL)
    m = soil.mass_kg[0]
    expect = (15.0 * m * v * v / (16.0 * scale * e_star * math.sqrt(R))) ** 0.4
    dt = hertz_contact_time_s(m, R, scale * e_star, v) / 400
    assert dt < model.stable_time_step()
    deepest = 0.0
    for _ in range(800):
        solver.step(state, state, control, dt=dt)
        deepest = max(deepest, R - state.soil_pos.numpy()[0, 2])
    assert deepest == pytest.approx(expect, rel=0.01)
    assert state.soil_vel.numpy()[0, 2] == pytest.approx(v, rel=1e-3)  # elastic rebound


def test_friction_and_rolling_resistance_hold_a_sphere_below_the_friction_angle():
    _, x, _, _, _, _ = _on_plane(20.0, mu=0.5, mu_r=0.5)
    assert np.ptp(x[2:]) < 1e-6 * R  # still (the elastic springs take up the load once)
    assert abs(x[-1]) < 1e-3 * R


def test_a_sphere_rolls_without_slipping_at_five_sevenths_g_sin_theta():
    t, _, v, _, _, _ = _on_plane(35.0, mu=0.5, mu_r=0.0, t_s=0.1)
    accel = np.polyfit(t[2:], v[2:], 1)[0]
    assert accel == pytest.approx(5 / 7 * G * math.sin(math.radians(35.0)), rel=0.01)


def test_above_the_friction_angle_a_sphere_slides_at_g_sin_minus_mu_cos():
    # tan 35 deg = 0.70 > 7/2 mu: it slips at the contact (and spins up)
    t, _, v, _, _, _ = _on_plane(35.0, mu=0.1, mu_r=0.0, t_s=0.1)
    accel = np.polyfit(t[2:], v[2:], 1)[0]
    th = math.radians(35.0)
    assert accel == pytest.approx(G * (math.sin(th) - 0.1 * math.cos(th)), rel=0.01)


def test_rolling_resistance_decelerates_a_rolling_sphere_as_the_epsd_model_says():
    # a constant torque mu_r R m g while rolling: dv/dt = -(5/7) mu_r g
    t, _, v, _, _, _ = _on_plane(0.0, mu=0.5, mu_r=0.05, v0=0.3, t_s=0.2)
    accel = np.polyfit(t[2:], v[2:], 1)[0]
    assert accel == pytest.approx(-5 / 7 * 0.05 * G, rel=0.02)


def _cloud(n=300, seed=0, squeeze=0.97):
    """A dense random cloud (overlapping) of n spheres, with random velocities and spins."""
    rng = np.random.default_rng(seed)
    side = int(round(n ** (1 / 3))) + 1
    grid = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    pos = grid * 2 * R * squeeze + rng.uniform(-0.05, 0.05, (n, 3)) * R
    return pos, R * rng.uniform(0.9, 1.1, n), rng.normal(0, 0.05, (n, 3)), rng.normal(0, 20.0, (n, 3))


def test_particle_contacts_balance_forces_and_moments():
    pos, rad, vel, omega = _cloud()
    pair = ContactPair(restitution=0.5, friction=0.5, rolling_friction=0.2, cohesion_J_m3=1e4)
    model = _soil_model(Soil(pos, rad, soil_soil=pair, velocities_m_s=vel))
    solver = Solver(model)
    state, control = model.state(), model.control()
    state.soil_omega.assign(omega)
    solver.advance(state, control, model.stable_time_step(), 40)  # build up tangential and rolling histories
    solver.measure(state, control)
    f, t, x = state.soil_force.numpy(), state.soil_torque.numpy(), state.soil_pos.numpy()
    scale = np.abs(f).max()
    assert scale > 0
    assert np.abs(f.sum(axis=0)).max() < 1e-9 * scale * len(f)
    # angular momentum: the sum of x cross F plus the torques vanishes (each pair's moments cancel)
    total = (np.cross(x, f) + t).sum(axis=0)
    assert np.abs(total).max() < 1e-9 * scale * R * len(f)


def test_lists_rebuilt_every_step_or_per_chunk_give_the_same_motion():
    pos, rad, vel, _ = _cloud(n=200, squeeze=1.15)  # a loose cloud, falling onto the ground
    pos[:, 2] += R
    soil = Soil(pos, rad, soil_soil=ContactPair(friction=0.5, rolling_friction=0.1), velocities_m_s=vel)
    results = []
    for graph_steps in (50, 1):
        model = _soil_model(soil, ground=True)
        solver = Solver(model, gravity_m_s2=(0, 0, -G), graph_steps=graph_steps)
        if graph_steps == 1:
            solver.soil.skin_min_m = solver.soil.skin_max_m = 1e-9  # a list of the pairs touching now, rebuilt every step
        state, control = model.state(), model.control()
        solver.advance(state, control, model.stable_time_step(), 1500)
        results.append((state.soil_pos.numpy(), solver.soil.rebuilds))
    (a, rebuilt_a), (b, rebuilt_b) = results
    assert rebuilt_b >= 1500 and rebuilt_a < 200
    assert np.abs(a - b).max() < 1e-6 * R


def test_particles_far_from_a_wall_are_not_tested_against_it_and_that_changes_nothing():
    """A cloud collapsing in a box of a floor and four walls: each particle is tested against a plane only while it
    can reach it within the chunk. The run is bit for bit the run that tests every particle against every plane
    (positions, spins, the contact histories with the walls), every wall and the floor carried soil, and at the
    start most particles were tested against no wall."""
    from mulchwarp.soilbed import box_walls

    pos, rad, vel, _ = _cloud(n=200, squeeze=1.15)
    pos += [2 * R, 2 * R, 1.2 * R]
    side = float(pos[:, :2].max()) + 2 * R
    out = []
    for masked in (True, False):
        b = ModelBuilder(None)
        b.add_soil(Soil(pos, rad, soil_soil=ContactPair(friction=0.5, rolling_friction=0.1), velocities_m_s=vel * 4.0))
        box_walls(b, side, side)
        model = b.finalize("cpu")
        solver = Solver(model, gravity_m_s2=(0, 0, -G))
        solver.soil.use_body_mask = masked
        state, control = model.state(), model.control()
        dt = model.stable_time_step()
        solver.advance(state, control, dt, 50)
        bits = solver.soil._body_mask.numpy()
        walls_tested = int(np.count_nonzero(bits & 0b11110))  # bits 1-4: the four walls (bit 0: the floor)
        pushed = set()
        for _ in range(8):
            solver.advance(state, control, dt, 400)
            m = solver.measure(state, control)
            pushed |= {k for k, f in m.soil["body_force_N"].items() if np.linalg.norm(f) > 0.0}
            assert m.soil["max_body_overlap_ratio"] < 0.1
        out.append((state.soil_pos.numpy(), state.soil_omega.numpy(), state.soil_body_hist_t.numpy(), walls_tested, pushed))
    for a, c in zip(out[0][:3], out[1][:3]):
        np.testing.assert_array_equal(a, c)
    assert out[0][4] == out[1][4] == {"floor", "wall_x0", "wall_x1", "wall_y0", "wall_y1"}
    assert out[0][3] < 0.5 * len(pos) and out[1][3] == len(pos)


def test_same_inputs_give_bit_identical_soil_runs():
    pos, rad, vel, _ = _cloud(n=120, squeeze=1.1)
    soil = Soil(pos, rad, soil_soil=ContactPair(friction=0.5, rolling_friction=0.1), velocities_m_s=vel)
    out = []
    for _ in range(2):
        model = _soil_model(soil, ground=True)
        solver = Solver(model, gravity_m_s2=(0, 0, -G))
        state, control = model.state(), model.control()
        solver.advance(state, control, model.stable_time_step(), 400)
        out.append((state.soil_pos.numpy().tobytes(), state.soil_omega.numpy().tobytes()))
    assert out[0] == out[1]


def test_a_particle_on_a_clamped_film_rests_on_it_and_the_clamps_carry_its_weight():
    film = rectangle_film(0.012, 0.012, 1e-3)
    x = film.node_pos_m
    edge = np.flatnonzero((x[:, 0] < 1e-9) | (x[:, 0] > 0.012 - 1e-9) | (x[:, 1] < 1e-9) | (x[:, 1] > 0.012 - 1e-9))
    mat = FilmMaterial()
    r = 0.75e-3  # light enough to come to rest on the hammock in a few of its periods
    soil = Soil(np.array([[0.006, 0.006, r + 2e-4]]), r, soil_film=ContactPair(restitution=0.2, friction=0.4))
    model = _soil_model(soil, film=film, material=mat, law=ElasticBond(stiffness_N_m=43.3, compression=True), clamp=edge)
    solver = Solver(model, gravity_m_s2=(0, 0, -G), damping=0.3, soil_damping=0.3)  # damped to come to rest (Cundall damping above ~0.5 holds a 1 % imbalance)
    state, control = model.state(), model.control()
    dt = model.stable_time_step()
    solver.advance(state, control, dt, 60_000)
    meas = solver.measure(state, control)
    weight = (soil.mass_kg[0] + model.total_mass_kg) * G  # the clamps carry their own nodes' weight too
    assert meas.clamp_force_N["edge"][2] == pytest.approx(weight, rel=0.01)
    assert meas.soil["max_film_overlap_ratio"] < 0.1
    assert meas.soil["kinetic_energy_J"] < 1e-9
    # the particle is above the film surface under it
    xs = state.soil_pos.numpy()[0]
    assert xs[2] > state.node_pos.numpy()[:, 2].min()


def test_rolling_resistance_on_the_film_is_the_film_pairs_own():
    """A sphere rolling on a flat, clamped film decelerates at (5/7) mu_r g with the soil-film pair's mu_r, not the
    soil's (the film branch of the law; the pair is one set of parameters per pair of materials)."""
    film = rectangle_film(0.03, 0.008, 1e-3)  # 8 mm along x, 30 mm along y: the sphere rolls along y
    clamp = np.arange(film.node_pos_m.shape[0])  # a rigid sheet: the sphere alone moves
    assert np.ptp(film.node_pos_m[:, 1]) == pytest.approx(0.03)
    results = {}
    for mu_r_film in (0.02, 0.06):
        soil = Soil(np.array([[0.004, 0.004, R]]), R, soil_soil=ContactPair(friction=0.5, rolling_friction=0.3),
                    soil_film=ContactPair(restitution=0.3, friction=0.5, rolling_friction=mu_r_film),
                    velocities_m_s=np.array([[0.0, 0.1, 0.0]]))  # fmt: skip
        model = _soil_model(soil, film=film, material=FilmMaterial(), law=ElasticBond(stiffness_N_m=43.3, compression=True), clamp=clamp)
        solver = Solver(model, gravity_m_s2=(0.0, 0.0, -G))
        state, control = model.state(), model.control()
        state.soil_pos.assign(np.array([[0.004, 0.004, model.node_radius_m + R - 1e-7]]))
        state.soil_omega.assign(np.array([[-0.1 / R, 0.0, 0.0]]))  # rolling along +y
        t, _, v = _sampled_motion(solver, state, control, 0, 1, 0.1)
        x = state.soil_pos.numpy()[0]
        assert x[1] < 0.03 - 2 * R and x[2] > R  # still rolling on the sheet
        results[mu_r_film] = np.polyfit(t[2:], v[2:], 1)[0]
    for mu_r_film, accel in results.items():
        assert accel == pytest.approx(-5 / 7 * mu_r_film * G, rel=0.02), (mu_r_film, results)


def test_the_soil_inputs_give_each_pair_its_own_parameters_or_the_soils():
    from mulchwarp.protocols.pullout import PulloutConfig

    cfg = PulloutConfig()
    _, soil_pair, film_pair = cfg.soil_parts()
    tool = cfg.body_pair()
    assert (film_pair.rolling_friction, film_pair.restitution) == (cfg.soil_rolling_friction, 0.3)
    assert (tool.friction, tool.rolling_friction, tool.restitution) == (soil_pair.friction, soil_pair.rolling_friction, soil_pair.restitution)
    cfg = PulloutConfig(film_rolling_friction=0.25, film_restitution=0.6, tool_friction=0.3, tool_rolling_friction=0.0, tool_restitution=0.7)
    _, soil_pair, film_pair = cfg.soil_parts()
    tool = cfg.body_pair()
    assert (film_pair.rolling_friction, film_pair.restitution) == (0.25, 0.6)
    assert (tool.friction, tool.rolling_friction, tool.restitution, tool.stiffness_scale) == (0.3, 0.0, 0.7, cfg.soil_tool_stiffness)
    assert (soil_pair.friction, soil_pair.rolling_friction) == (cfg.soil_friction, cfg.soil_rolling_friction)
    with pytest.raises(InputError, match="film_restitution"):
        PulloutConfig(film_restitution=0.0)


def test_bad_soil_input_is_refused_naming_the_parameter():
    with pytest.raises(InputError, match="radii_m"):
        Soil(np.zeros((2, 3)), -1.0)
    with pytest.raises(InputError, match="restitution"):
        ContactPair(restitution=0.0)
    with pytest.raises(InputError, match="poisson_ratio"):
        SoilMaterial(poisson_ratio=0.5)
    with pytest.raises(InputError, match="positions_m"):
        Soil(np.zeros((0, 3)), R)
    with pytest.raises(InputError, match="youngs_modulus_Pa"):
        ElasticSolid(0.0, 0.3)
    with pytest.raises(InputError, match="stiffness_scale"):
        ContactPair(stiffness_scale=0.5)


def test_rolling_resistance_between_particles_acts_like_on_a_plane():
    # a sphere rolling on a fixed, very large sphere (a curved floor, R* = r R / (r + R)): the pair branch of the law
    big = 100.0
    soil = Soil(np.array([[0.0, 0.0, -big], [0.0, 0.0, R - 1e-7]]), np.array([big, R]), fixed=np.array([True, False]),
                soil_soil=ContactPair(restitution=0.3, friction=0.5, rolling_friction=0.05),
                velocities_m_s=np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]]))  # fmt: skip
    model = _soil_model(soil)
    solver = Solver(model, gravity_m_s2=(0.0, 0.0, -G))
    state, control = model.state(), model.control()
    state.soil_omega.assign(np.array([[0.0, 0.0, 0.0], [0.0, 0.3 / R, 0.0]]))
    t, _, v = _sampled_motion(solver, state, control, 1, 0, 0.1)
    r_eff = R * big / (R + big)
    # over 25 mm of a 100 m sphere the slope is 2.5e-4 rad: flat enough
    accel = np.polyfit(t[2:], v[2:], 1)[0]
    assert accel == pytest.approx(-5 / 7 * 0.05 * G * r_eff / R, rel=0.02)


@pytest.mark.parametrize("load", [300.0, 1000.0])
def test_a_film_pinched_between_two_grains_stays_stable(load):
    """A grain `load` times denser than soil presses the film onto a fixed grain: the pinched nodes feel two contacts,
    deeper than the one the stable step counts (6-8 % of r against 1 %). They must not ring: their speed stays that of
    the settling (under 0.5 m/s). Integrated with their own mass they ring up to 19-30 m/s (kernels.node_integrate's
    stable mass is what holds them)."""
    film = rectangle_film(0.006, 0.006, 1e-3)
    b = ModelBuilder(film, FilmMaterial(), ElasticBond(43.3, compression=True))
    r, nr = 1.5e-3, FilmMaterial().node_radius_m
    c = np.array([0.003, 0.003, 0.0])
    pos = np.array([c - [0.0, 0.0, r + nr], c + [0.0, 0.0, r + nr + 1e-6]])
    b.add_soil(Soil(pos, np.array([r, r]), material=SoilMaterial(density_kg_m3=2650.0 * load), fixed=np.array([True, False])))
    model = b.finalize("cpu")
    solver = Solver(model, gravity_m_s2=(0.0, 0.0, -9.81))
    state, control = model.state(), model.control()
    pinched = np.linalg.norm(model.film.node_pos_m[:, :2] - c[:2], axis=1) < 1.2e-3
    fastest = 0.0
    for _ in range(40):
        solver.advance(state, control, 0.9 * solver.stable_dt_s, 100)
        fastest = max(fastest, float(np.linalg.norm(state.node_vel.numpy()[pinched], axis=1).max()))
    squeeze = (2 * (r + nr) - (state.soil_pos.numpy()[1, 2] - state.soil_pos.numpy()[0, 2])) / r
    assert squeeze > 0.05  # pressed well past the step's reference overlap (1 % of r on each side)
    assert fastest < 0.5 and (state.bond_broken_step.numpy() < 0).all()
    solver.measure(state)
    solver.advance(state, control, 0.9 * solver.stable_dt_s, 10)
    seen = solver.measure(state).soil  # the stable mass is reported, and counted since the last measure only
    assert 0 < seen["stable_mass_node_steps"] <= 10 * pinched.sum() and seen["stable_mass_max_ratio"] > 1.0
