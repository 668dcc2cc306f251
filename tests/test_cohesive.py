"""The cohesive (softening) bond law: kernel against a NumPy reference, energy per bond, per-bond scaling, mesh objectivity."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

import mulchwarp as mw
from mulchwarp import kernels
from mulchwarp.protocols import tensile

ROOT = Path(__file__).resolve().parents[1]


def _bilinear_path(stretches, k, f0, s_f):
    """Independent reference: bilinear envelope, secant unloading from the largest stretch, zero once s_max >= s_f."""
    out, s_max, s0, broken = [], 0.0, f0 / k, False
    for s in stretches:
        if broken:
            out.append(0.0)
            continue
        if s <= 0:
            out.append(0.0)
            continue
        s_max = max(s_max, s)
        if s_max >= s_f:
            broken = True
            out.append(0.0)
        elif s_max <= s0:
            out.append(k * s)
        else:
            out.append(f0 * (s_f - s_max) / (s_f - s0) * s / s_max)
    return np.array(out)


def _run_kernel(stretches, L0, k, f0, s_f):
    d = "cpu"
    broken = wp.array([-1], dtype=wp.int64, device=d)
    ff = wp.zeros(1, dtype=wp.float64, device=d)
    smax = wp.zeros(1, dtype=wp.float64, device=d)
    got = []
    for n, s in enumerate(stretches):
        pos = wp.array([[0.0, 0.0, 0.0], [L0 + s, 0.0, 0.0]], dtype=wp.vec3d, device=d)
        force = wp.zeros(2, dtype=wp.vec3d, device=d)
        wp.launch(kernels.bond_forces_cohesive, dim=1,
                  inputs=[wp.array([[0, 1]], dtype=wp.vec2i, device=d), wp.array([[L0, k, f0]], dtype=wp.vec3d, device=d),
                          wp.array([s_f], dtype=wp.float64, device=d), 0, 2, pos, wp.array([n], dtype=wp.int64, device=d),
                          broken, ff, smax],
                  outputs=[broken, ff, smax, force, wp.zeros(1, dtype=wp.float64, device=d)], device=d)  # fmt: skip
        got.append(force.numpy()[0, 0])
    return np.array(got), int(broken.numpy()[0])


def test_cohesive_kernel_traces_load_unload_reload_and_separation():
    k, L0, f0, s_f = 40.0, 1e-3, 0.02, 2e-3  # s0 = 0.5 mm
    path = np.concatenate([np.linspace(0, 1.2e-3, 60), np.linspace(1.2e-3, 0.3e-3, 40), np.linspace(0.3e-3, 1.6e-3, 60),
                           np.linspace(1.6e-3, 2.2e-3, 20), np.linspace(2.2e-3, 1.0e-3, 10)])  # fmt: skip
    got, broken = _run_kernel(path, L0, k, f0, s_f)
    np.testing.assert_allclose(got, _bilinear_path(path, k, f0, s_f), rtol=1e-9, atol=1e-15)
    assert broken >= 0 and np.all(got[-10:] == 0.0)  # separated for good: exactly zero force


def test_a_bond_dissipates_half_peak_force_times_separation_stretch():
    k, L0, f0, s_f = 40.0, 1e-3, 0.02, 2e-3
    s = np.linspace(0.0, 2.0e-3, 20001)
    f, _ = _run_kernel(s[::50], L0, k, f0, s_f)
    work = np.trapezoid(f, s[::50])
    assert work == pytest.approx(0.5 * f0 * s_f, rel=2e-3)


@pytest.mark.parametrize("spacing_mm", [1.0, 0.5])
def test_per_bond_parameters_scale_with_bond_length(spacing_mm):
    """F_0 = (3/4) sigma D L_b, E_b = G_c D L_b / (1 + sqrt 2): s_f is the same for every bond and every spacing."""
    u = spacing_mm * 1e-3
    film = mw.rectangle_film(0.004, 0.004, u)
    law = mw.CohesiveBond(43.3, strength_Pa=5e6, fracture_energy_J_m2=2e4, thickness_m=1e-5, spacing_m=u)
    model = mw.ModelBuilder(film, mw.FilmMaterial(), law).finalize("cpu")
    L = film.bond_length_m
    np.testing.assert_allclose(model.bond_break_force_np, 0.75 * 5e6 * 1e-5 * L, rtol=1e-12)
    s_f = model.law_arrays["bond_separation_stretch"].numpy()
    np.testing.assert_allclose(s_f, 8 * 2e4 / (3 * (1 + math.sqrt(2)) * 5e6), rtol=1e-12)
    energy = 0.5 * model.bond_break_force_np * s_f
    np.testing.assert_allclose(energy, 2e4 * 1e-5 * L / (1 + math.sqrt(2)), rtol=1e-12)
    # a straight crack along x cuts 1 axial and 2 diagonal bonds per cell: exactly G_c D per unit length
    axial, diag = energy[np.argmax(L)], energy[np.argmin(L)]
    assert (axial + 2 * diag) / u == pytest.approx(2e4 * 1e-5, rel=1e-12)


def test_snap_back_is_refused_with_the_smallest_fracture_energy():
    film = mw.rectangle_film(0.004, 0.004, 2e-3)
    law = mw.CohesiveBond(43.3, strength_Pa=16e6, fracture_energy_J_m2=1e3, thickness_m=1e-5, spacing_m=2e-3)
    with pytest.raises(mw.InputError, match="fracture_energy_J_m2 .* too small.* use fracture_energy_J_m2 >"):
        mw.ModelBuilder(film, mw.FilmMaterial(), law).finalize("cpu")


@pytest.mark.parametrize(("strength_Pa", "fracture_energy_J_m2", "strip_m"), [(5e6, 2e4, (0.006, 0.018)), (8.9e6, 7.85e4, (0.01, 0.03))])
def test_tensile_elongation_at_break_is_mesh_objective(tmp_path, strength_Pa, fracture_energy_J_m2, strip_m):
    """With the cohesive law, halving u changes the elongation at separation by < 5 % (paper's law: -11 % on the
    6 x 18 mm strip), for the study's film and for the resolved one (whose 9.7 mm separation stretch needs a longer strip)."""
    out = {}
    for u in (1e-3, 0.5e-3):
        cfg = tensile.TensileConfig(width_m=strip_m[0], length_m=strip_m[1], spacing_m=u, speedup=200.0, frames=400, bond_law="cohesive",
                                    cohesive_strength_Pa=strength_Pa, fracture_energy_J_m2=fracture_energy_J_m2)  # fmt: skip
        out[u] = tensile.run(cfg, out_dir=tmp_path / str(u), write_usd=False, progress=False)["elongation_at_separation"]
    assert abs(out[0.5e-3] / out[1e-3] - 1.0) < 0.05


def test_trouser_tear_is_far_less_mesh_dependent_than_the_paper_law_and_smooth():
    """Reduced trouser (12 x 24 mm, slit 9 mm) at u = 1 and 0.5 mm, cohesive vs the paper's elastic-brittle bond:
    the cohesive bonds dissipate G_c D per unit tear length at both spacings, their mean tear force changes with u
    several times less than the paper's law's (whose force falls with u) and stays near the Rivlin-Thomas force of
    G_c, the grips' work covers what the bonds dissipate and store, and their saw-tooth is small and shrinks with u
    (tools/tear_mesh_study.py runs the 20 x 40 mm specimen)."""
    sys.path.insert(0, str(ROOT / "tools"))
    from tear_mesh_study import COHESIVE, ELASTIC, SMALL_SPECIMEN, run_case

    runs = {(law["bond_law"], u): run_case(u, law, specimen=SMALL_SPECIMEN, frames=300) for law in (COHESIVE, ELASTIC) for u in (1e-3, 0.5e-3)}
    change = {name: runs[(name, 0.5e-3)]["mean_tear_force_N"] / runs[(name, 1e-3)]["mean_tear_force_N"] - 1.0 for name in ("cohesive", "elastic")}
    for u in (1e-3, 0.5e-3):
        r = runs[("cohesive", u)]
        assert r["torn_mm"] > 6.0
        assert r["dissipated_per_length_over_GcD"] == pytest.approx(1.0, abs=0.1)
        assert r["mean_tear_force_N"] == pytest.approx(r["predicted_tear_force_N"], rel=0.3)
        budget = r["energy_per_length_over_GcD"]  # the film is passive: the grips' work covers all it dissipates and stores
        assert budget["broken_bonds"] == pytest.approx(1.0, abs=0.1) and budget["damaged_intact_bonds"] > 0.0
        assert budget["dynamics"] > 0.0
    assert change["elastic"] < -0.2  # the paper's law: the tear force falls with u
    assert abs(change["cohesive"]) < abs(change["elastic"]) / 3.0
    fine, coarse = runs[("cohesive", 0.5e-3)], runs[("cohesive", 1e-3)]
    assert fine["sawtooth_rel_std"] < coarse["sawtooth_rel_std"] < runs[("elastic", 1e-3)]["sawtooth_rel_std"] / 3.0


def test_a_resolved_cohesive_tear_meets_the_rivlin_thomas_force_at_both_spacings():
    """The film the u = 1 mm lattice resolves (sigma 8.9 MPa, G_c 7.85e4 J/m^2: separation stretch 9.7 u, peak strain
    sigma/E 1.3) on a 20 x 20 mm trouser (slit 8 mm, legs 10 mm, clamped over 3 mm): the mean tear force is within 10 %
    of the force the derivation predicts from G_c and D at u = 1 and 0.5 mm, and changes by < 5 % between them
    (docs/tear.md, "A resolved tear", runs the 40 x 40 mm specimen and 0.25 mm)."""
    sys.path.insert(0, str(ROOT / "tools"))
    from tear_mesh_study import RESOLVED, RESOLVED_SMALL_SPECIMEN, run_case

    runs = {u: run_case(u, RESOLVED, specimen=RESOLVED_SMALL_SPECIMEN, frames=300) for u in (1e-3, 0.5e-3)}
    for r in runs.values():
        assert r["torn_mm"] == pytest.approx(12.0)  # torn through, along the slit line
        assert r["mean_tear_force_N"] == pytest.approx(r["predicted_tear_force_N"], rel=0.1)
    assert runs[0.5e-3]["mean_tear_force_N"] == pytest.approx(runs[1e-3]["mean_tear_force_N"], rel=0.05)


def test_energy_budget_accounts_for_all_work_done_on_the_bonds():
    """Drive a small film along a load / unload / reload path past separation; the work the kernel's forces take,
    summed step by step, equals bond_energy_J's dissipated + stored energy (and its stored part is the kernel's)."""
    from mulchwarp.laws.cohesive import bond_energy_J

    film = mw.rectangle_film(0.004, 0.004, 1e-3)
    law = mw.CohesiveBond(43.3, strength_Pa=5e6, fracture_energy_J_m2=2e4, thickness_m=1e-5, spacing_m=1e-3, compression=True)
    model = mw.ModelBuilder(film, mw.FilmMaterial(), law).finalize("cpu")
    state = model.state()
    rest = model.node_rest_pos.numpy()
    field = np.random.default_rng(3).normal(0.0, 1.5e-3, rest.shape)  # a rough displacement field [m] at amplitude 1
    amplitude = np.concatenate([np.linspace(0, 1, 1500), np.linspace(1, 0.2, 600), np.linspace(0.2, 2.5, 3000)])
    force = wp.zeros(model.node_count, dtype=wp.vec3d, device="cpu")
    energy = wp.zeros(1, dtype=wp.float64, device="cpu")
    work, prev_f, prev_x = 0.0, np.zeros_like(rest), rest
    for a in amplitude:
        x = rest + a * field
        state.node_pos.assign(x)
        force.zero_()
        law.launch(model, state, state, force, energy, 2, 0.0)
        f = force.numpy()
        work -= 0.5 * np.sum((f + prev_f) * (x - prev_x))  # the work done against the bond forces
        prev_f, prev_x = f, x
    dissipated, stored = bond_energy_J(model, state)
    intact = state.bond_intact()
    smax = state.bond_max_stretch.numpy()
    s0 = model.bond_break_force_np / model.bond_params.numpy()[:, 1]
    assert (~intact).sum() > 5 and (intact & (smax > s0)).sum() > 5  # some bonds broke, others are damaged but intact
    assert dissipated.sum() + stored.sum() == pytest.approx(work, rel=2e-3)
    energy.zero_()
    force.zero_()
    law.launch(model, state, state, force, energy, 0, 0.0)
    assert stored.sum() == pytest.approx(float(energy.numpy()[0]), rel=1e-9)


def test_the_law_reports_and_warns_how_well_the_lattice_resolves_the_tear():
    """The summary's resolution numbers: s_f / u = 8 G_c / (3 (1 + sqrt 2) sigma u) and the peak strain F_0 / (k u),
    with a warning below 8 cells or a peak strain of 1.3 (the measured thresholds, docs/tear.md)."""
    film = mw.rectangle_film(0.004, 0.004, 1e-3)
    cases = {(5e6, 2e4): 2, (16e6, 6e4): 1, (8.9e6, 7.85e4): 0}  # film -> warnings expected
    for (sigma, gc), n_warn in cases.items():
        law = mw.CohesiveBond(43.3, strength_Pa=sigma, fracture_energy_J_m2=gc, thickness_m=1e-5, spacing_m=1e-3)
        model = mw.ModelBuilder(film, mw.FilmMaterial(), law).finalize("cpu")
        d = law.diagnostics(model, 0.0)
        assert d["separation_stretch_over_spacing"] == pytest.approx(8 * gc / (3 * (1 + math.sqrt(2)) * sigma * 1e-3), rel=1e-12)
        assert d["peak_strain"] == pytest.approx(0.75 * sigma * 1e-5 / 43.3, rel=1e-12)
        assert len(d.get("warnings", [])) == n_warn


def test_an_unresolved_cohesive_film_is_warned_about_before_the_run(tmp_path, caplog):
    """A run of a film the lattice does not resolve logs the law's warning, and its summary keeps it."""
    import json
    import logging

    cfg = tensile.TensileConfig(width_m=0.004, length_m=0.008, spacing_m=1e-3, speedup=400.0, frames=20, bond_law="cohesive",
                                cohesive_strength_Pa=16e6, fracture_energy_J_m2=6e4)  # fmt: skip
    with caplog.at_level(logging.WARNING, logger="mulchwarp"):
        tensile.run(cfg, out_dir=tmp_path / "run", write_usd=False, progress=False)
    logged = [r.getMessage() for r in caplog.records if "separation stretch is only" in r.getMessage()]
    assert len(logged) == 1 and "use a spacing <= 0.518 mm" in logged[0]
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["bond_law"]["warnings"] == logged
