"""Soil beds: pouring, packing against published values, save/load, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

from mulchwarp import InputError, ModelBuilder, Solver
from mulchwarp.soil import ContactPair
from mulchwarp.soilbed import BedSpec, box_walls, load_bed, porosity, pour_bed


@pytest.fixture(scope="module")
def frictional_bed():
    pair = ContactPair(restitution=0.5, friction=0.5, rolling_friction=0.1)
    return pour_bed(BedSpec(length_m=0.04, width_m=0.04, depth_m=0.02, radius_spread=0.0, soil_soil=pair, soil_body=pair), device="cpu")


def test_a_poured_monodisperse_frictional_bed_is_a_random_loose_packing(frictional_bed):
    # random loose packing of frictional spheres: solid fraction 0.536 (Song, Wang & Makse 2008, mu -> inf)
    # to 0.555 (Onoda & Liniger 1990): porosity 0.445-0.464; random close packing is 0.36
    stats = frictional_bed.stats
    assert stats["settled"]
    assert 0.44 <= stats["porosity"] <= 0.47
    assert stats["bulk_density_kg_m3"] == pytest.approx(2650.0 * (1.0 - stats["porosity"]))
    assert stats["max_overlap_ratio"] < 0.05


def test_less_friction_packs_denser():
    pair = ContactPair(restitution=0.5, friction=0.1, rolling_friction=0.0)
    bed = pour_bed(BedSpec(length_m=0.04, width_m=0.04, depth_m=0.02, radius_spread=0.0, soil_soil=pair, soil_body=pair), device="cpu")
    assert bed.stats["porosity"] < 0.41  # towards random close packing (0.36)


def test_porosity_of_a_known_packing():
    # a simple cubic lattice of touching spheres: porosity 1 - pi/6, whatever box of whole cells is measured
    r = 1e-3
    g = np.arange(12) * 2 * r
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    phi = porosity(pos, np.full(len(pos), r), (4 * r, 4 * r, 4 * r), (16 * r, 16 * r, 16 * r), samples=400_000)
    assert phi == pytest.approx(1 - np.pi / 6, abs=0.003)


def test_a_saved_bed_loads_exactly_and_stays_at_rest(frictional_bed, tmp_path):
    path = frictional_bed.save(tmp_path / "bed.npz")
    bed = load_bed(path)
    assert np.array_equal(bed.positions_m, frictional_bed.positions_m) and np.array_equal(bed.radii_m, frictional_bed.radii_m)
    assert bed.spec == frictional_bed.spec and bed.stats["porosity"] == frictional_bed.stats["porosity"]
    builder = ModelBuilder(None)
    builder.add_soil(bed.soil())
    box_walls(builder, bed.spec.length_m, bed.spec.width_m)
    model = builder.finalize("cpu")
    solver = Solver(model, gravity_m_s2=(0, 0, -9.81))
    state, control = model.state(), model.control()
    solver.advance(state, control, model.stable_time_step(), 2000)
    moved = np.linalg.norm(state.soil_pos.numpy() - bed.positions_m, axis=1)
    assert np.median(moved) < 0.02 * bed.spec.radius_m  # a settled bed re-settles in place (contact springs start unloaded)


def test_bad_bed_input_is_refused():
    with pytest.raises(InputError, match="radius_spread"):
        BedSpec(radius_spread=0.7)
    with pytest.raises(InputError, match="at least 4 radii"):
        BedSpec(length_m=0.004)
    with pytest.raises(InputError, match="does not exist"):
        load_bed("/nonexistent/bed.npz")


def _scene():
    """Film on the ground, a few particles falling on it, a sphere body moving through: every kind of state."""
    from mulchwarp import FilmMaterial, rectangle_film
    from mulchwarp.bodies import Motion, sphere
    from mulchwarp.laws import ElasticBond
    from mulchwarp.soil import Soil

    film = rectangle_film(0.01, 0.01, 1e-3)
    film = type(film)(film.node_pos_m + [0, 0, 5e-6], film.facet_nodes, film.bond_nodes, film.facet_bonds, film.topology, film.spacing_m)
    rng = np.random.default_rng(3)
    pos = np.stack([rng.uniform(0.002, 0.008, 12), rng.uniform(0.002, 0.008, 12), 0.002 + 0.0035 * np.arange(12)], axis=1)
    soil = Soil(pos, 1.5e-3, soil_soil=ContactPair(friction=0.5, rolling_friction=0.1), velocities_m_s=rng.normal(0, 0.05, (12, 3)))
    b = ModelBuilder(film, FilmMaterial(), ElasticBond(stiffness_N_m=43.3, break_force_N=0.05))
    b.add_soil(soil)
    b.add_ground(0.0)
    b.add_body("ball", sphere(2e-3, (0.005, -0.003, 0.0025)), Motion(velocity_m_s=(0.0, 0.2, 0.0), pivot_m=(0.005, -0.003, 0.0025)))
    model = b.finalize("cpu")
    return model, Solver(model, gravity_m_s2=(0, 0, -9.81), damping=0.1)


def test_a_run_resumed_from_a_checkpoint_is_bit_identical(tmp_path):
    from mulchwarp.checkpoint import load_checkpoint, save_checkpoint

    model, solver = _scene()
    state, control = model.state(), model.control()
    dt = 0.9 * model.stable_time_step()
    for _ in range(4):
        solver.advance(state, control, dt, 250)
    assert solver.soil.rebuilds > 1

    model2, solver2 = _scene()
    s2, c2 = model2.state(), model2.control()
    for _ in range(2):
        solver2.advance(s2, c2, dt, 250)
    save_checkpoint(tmp_path / "run.ckpt.npz", s2, c2)
    del model2, solver2, s2, c2
    model3, solver3 = _scene()
    s3, c3 = load_checkpoint(tmp_path / "run.ckpt.npz", model3)
    for _ in range(2):
        solver3.advance(s3, c3, dt, 250)
    a, b = state.arrays(), s3.arrays()
    assert set(a) == set(b)
    different = [k for k in a if a[k].numpy().tobytes() != b[k].numpy().tobytes()]
    assert not different
    # the run did something: particles moved, the ball too
    assert np.abs(state.soil_pos.numpy() - model.soil.soil.positions_m).max() > 1e-4
    assert state.body_pivot.numpy()[1, 1] - (-0.003) == pytest.approx(0.2 * state.time_s, rel=1e-6)


def test_a_checkpoint_of_another_model_is_refused(tmp_path):
    from mulchwarp.checkpoint import load_checkpoint, save_checkpoint

    model, _ = _scene()
    path = save_checkpoint(tmp_path / "a.npz", model.state(), model.control())
    builder = ModelBuilder(None)
    builder.add_soil(pour_bed.__globals__["Soil"](np.zeros((3, 3)) + np.arange(3)[:, None] * 0.01, 1e-3))
    with pytest.raises(InputError, match="another model"):
        load_checkpoint(path, builder.finalize("cpu"))
