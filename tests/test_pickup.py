"""Tine pickup (issue 13): the preview scene's run folder, its invariants, the depth trend, the tools' paths."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from mulchwarp import InputError
from mulchwarp.protocols import pickup

DEPTHS_MM = (2.0, 5.0, 7.5)


def MEASURED_DRAFT(x_mm: float) -> float:  # noqa: N802 - a measured draft [N] over the travel (the --reference of the 5 mm run)
    return 0.1 + 0.002 * x_mm


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mulchwarp-cache"))


@pytest.fixture(scope="module")
def depth_runs(tmp_path_factory):
    """The preview at three working depths (one prepared scene); the middle one writes the whole run folder."""
    mp = pytest.MonkeyPatch()
    mp.setenv("MULCHWARP_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mulchwarp-cache"))
    out = tmp_path_factory.mktemp("pickup")
    (out / "draft.csv").write_text("displacement_mm,force_N\n" + "".join(f"{x:g},{MEASURED_DRAFT(x)!r}\n" for x in range(0, 61, 3)))
    runs = {}
    try:
        for d in DEPTHS_MM:
            full = d == 5.0
            cfg = pickup.PickupConfig(preview=True, frames=40, working_depth_m=d * 1e-3)
            runs[d] = (out / f"d{d:g}", pickup.run(cfg, out_dir=out / f"d{d:g}", progress=False, write_usd=full, animate=full,
                                                   pictures=full, reference=out / "draft.csv" if full else None))  # fmt: skip
    finally:
        mp.undo()
    return runs


def test_preview_run_folder_and_mass_bookkeeping(depth_runs):
    folder, summary = depth_runs[5.0]
    for name in ("curve.csv", "summary.json", "curve.png", "side.png", "top.png", "pickup.usdc", "config.resolved.json", "animation.gif"):
        assert (folder / name).is_file()
    on_disk = json.loads((folder / "summary.json").read_text())
    assert on_disk["lifted_fraction"] == summary["lifted_fraction"]
    # the pieces add up to the film: lifted + left = 1, fragment masses sum to the film's
    assert summary["lifted_fraction"] + summary["left_in_soil_fraction"] == pytest.approx(1.0)
    assert summary["fragment_mass_sum_kg"] == pytest.approx(summary["film_mass_kg"], rel=1e-12)
    assert 0.0 <= summary["torn_off_left_fraction"] <= summary["left_in_soil_fraction"]
    assert 0.0 <= summary["on_tool_fraction"] <= 1.0 and 0.0 <= summary["lifted_not_on_tool_fraction"] <= summary["lifted_fraction"]
    assert summary["mean_draft_N"] > 0  # the soil resists the tine
    # the run ends where the tool's path does, and says so in a pickup's words (it said "the maximum elongation 1.55")
    assert summary["status"] == "max_elongation" and summary["message"].startswith("the tool's pass over"), summary["message"]
    # the preparation keeps the bin and the run's burial; the heavy-film twin it settled on has served and is gone
    from mulchwarp.scenecache import entries
    from mulchwarp.scenecache import cache_dir

    kinds = {e.kind for e in entries(cache_dir())}
    assert {"pickup", "pickup_base"} <= kinds and "pickup_twin" not in kinds


def test_a_measured_draft_is_compared_and_drawn(depth_runs):
    """--reference on a pickup: a measured draft against the tool's travel, compared with the run's draft (its peak, the
    rms difference over the travel both cover, linear between the measured points), and no elongation at break (a
    pass is not a break test)."""
    folder, summary = depth_runs[5.0]
    ref = summary["reference"]
    rows = np.genfromtxt(folder / "curve.csv", delimiter=",", names=True)
    d, draft = rows["displacement_m"], rows["tine_draft_N"]
    assert ref["peak_force_N"] == pytest.approx(MEASURED_DRAFT(60.0), rel=1e-12)
    assert ref["peak_force_difference_N"] == pytest.approx(draft.max() - MEASURED_DRAFT(60.0), abs=1e-6)  # (curve.csv: 9 digits)
    grid = np.linspace(max(d.min(), 0.0), min(d.max(), 0.06), 200)
    want = np.sqrt(np.mean((np.interp(grid, d, draft) - (0.1 + 0.002 * grid * 1e3)) ** 2))
    assert ref["rms_force_error_N"] == pytest.approx(want, rel=1e-5) and "elongation_at_break" not in ref
    assert json.loads((folder / "summary.json").read_text())["reference"] == ref and (folder / "curve.png").is_file()


@pytest.mark.parametrize("depth", DEPTHS_MM)
def test_nothing_passes_into_the_tine(depth_runs, depth):
    _, s = depth_runs[depth]
    assert s["max_penetration_m"] < 0.1 * 1e-5  # film nodes stay out of the tine (thickness 10 um)
    assert s["max_soil_body_overlap_ratio"] < 0.1  # soil grains overlap the tine and walls by under a tenth of a radius
    if s["broken_bonds"] == 0:  # (a grain that tears the film drops through its new hole, grazing the rim: not a penetration)
        assert s["max_soil_film_overlap_ratio"] < 0.1
    # nothing flings the film: its rms speed stays near the tine's (1.0-1.7 x at 5 and 7.5 mm; 69 x where the soil-film
    # contact kicked it, docs/pickup.md). At 2 mm, with the film in one step per step of the soil (film_substeps 1),
    # grains pinching its nodes kick it to 4.0-7.8 x (four seeds); in the default 4 sub-steps 1.4-2.5 x (docs/pickup.md,
    # "The step decides how hard the film is kicked")
    assert s["film_speed_check"]["held"] and s["film_speed_check"]["ratio"] < 3.0


def test_the_film_speed_check_is_the_rms_speed_of_the_most_energetic_row(caplog):
    ke = np.array([0.0, 1e-6, 4e-6, 2e-6])  # J, a film of 2 mg: 2 m/s rms at the third row
    held = pickup.film_speed_check(ke, 2e-6, 1.0)
    assert held["peak_rms_speed_m_s"] == pytest.approx(np.sqrt(2 * 4e-6 / 2e-6), rel=1e-12)
    assert held["ratio"] == pytest.approx(2.0, rel=1e-12) and held["held"] and held["warning"] is None
    with caplog.at_level(logging.WARNING, logger="mulchwarp"):
        flung = pickup.film_speed_check(ke, 2e-6, 0.3)  # 6.7 x a slow tool's speed
    assert not flung["held"] and flung["ratio"] == pytest.approx(2.0 / 0.3, rel=1e-12)
    assert flung["warning"] in caplog.text and "6.67 x" in flung["warning"] and "--dt-s" not in flung["warning"]
    shorter = pickup.film_speed_check(ke, 2e-6, 0.3, dt_s=1.2e-6)  # with the run's step: names a quarter of it
    assert "--dt-s 3e-07" in shorter["warning"] and "--film-substeps 4," in shorter["warning"]
    finer = pickup.film_speed_check(ke, 2e-6, 0.3, dt_s=1.2e-6, film_substeps=4)  # or 4 x the run's sub-steps
    assert "--film-substeps 16," in finer["warning"]


@pytest.mark.parametrize("depth", DEPTHS_MM)
def test_the_tine_starts_clear_of_the_soil(depth_runs, depth):
    folder, _ = depth_runs[depth]
    header = (folder / "curve.csv").read_text().splitlines()[0].split(",")
    first = np.loadtxt(folder / "curve.csv", delimiter=",", skiprows=1, max_rows=1)
    cols = [i for i, c in enumerate(header) if c.startswith("tine_") and "_soil_force_" in c]
    assert cols and np.all(first[cols] == 0.0)  # a tool that starts among the grains kicks them off at t = 0


def test_a_deep_tine_is_placed_clear_of_every_grain():
    # at 8.5 mm of the preview's 12 mm (the deepest allowed) an 8 mm drop would start the tine among the surface grains
    from scipy.spatial import cKDTree

    setup = pickup.build(pickup.PickupConfig(preview=True, working_depth_m=0.0085), log=lambda *a: None)
    model = setup.model
    verts = np.concatenate([np.asarray(b.shape.mesh.vertices) for b in model.bodies.bodies if b.name.startswith("tine")])
    x = setup.spec.initial_state.soil_pos.numpy()
    r = model.soil.radius_np
    gap = cKDTree(verts).query(x)[0] - r  # to the nearest vertex of the tine's fine mesh (~1 mm apart)
    assert gap.min() > 0.0
    # and by the rule: its lowest point starts 1 mm above the highest grain top under where it goes down (to 0.3 mm: the
    # rule reads the poured bin, the run starts from it settled under the film and the burial)
    low = verts[np.argmin(verts[:, 2])]
    near = np.abs(x[:, 0] - (low[0] - 0.006)) < pickup.START_WINDOW_M
    assert low[2] >= (x[near, 2] + r[near]).max() + 0.7e-3


def test_a_deeper_tine_pulls_harder_moves_more_soil_and_lifts_no_less(depth_runs):
    s = [depth_runs[d][1] for d in DEPTHS_MM]
    draft = [x["mean_draft_N"] for x in s]
    moved = [x["soil_particles_moved"] for x in s]
    assert draft[0] < draft[1] < draft[2], draft
    assert moved[0] < moved[1] < moved[2], moved
    # the film lies on the surface: every depth gets under it, so the lifted fraction cannot fall with depth
    lifted = [x["lifted_fraction"] for x in s]
    assert all(b >= a - 0.02 for a, b in zip(lifted, lifted[1:])), lifted


def test_a_tine_above_the_soil_touches_nothing(tmp_path):
    # one film step per step of the soil: nothing reaches the tine either way, and the sub-steps (soil-film contact
    # only) would make this check 1.5 x slower
    setup = pickup.build(pickup.PickupConfig(preview=True, frames=20, working_depth_m=-0.015, film_substeps=1), log=lambda *a: None)
    from mulchwarp.protocol import run_protocol

    result = run_protocol(setup.spec, tmp_path / "above", progress=False)
    assert result.column("broken_bonds").max() == 0
    assert np.abs(result.column("tine_draft_N")).max() == 0.0 and np.abs(result.column("tine_vertical_N")).max() == 0.0
    assert result.column("tine_tip_contacts").max() == 0 and result.column("tine_shank_contacts").max() == 0
    assert result.column("film_lifted_fraction").max() == 0.0 and result.column("film_on_tool_fraction").max() == 0.0


def _posed(motion, placed, t):
    """World vertices of the placed parts at time t."""
    pivot, rot = motion.pose_at(t)
    v = np.concatenate([np.asarray(s.mesh.vertices) for _, s in placed])
    return pivot + (v - np.asarray(motion.pivot_m)) @ rot.T


@pytest.mark.parametrize("tine", ["spring", "rotary"])
def test_the_tools_lowest_point_reaches_the_working_depth_and_no_deeper(tine):
    cfg = pickup.PickupConfig(tine=tine, working_depth_m=0.006)
    g = cfg.geometry()
    surface = 0.015
    placed, motion, (t0, t1, t2), travel = pickup.tool_path(cfg, g, surface)
    times = np.linspace(0.0, t2, 400)
    lowest = np.array([_posed(motion, placed, t)[:, 2].min() for t in times])
    assert lowest[0] > surface  # it starts out of the soil
    assert lowest.min() == pytest.approx(surface - 0.006, abs=1e-4)  # the working depth, to the mesh's facets
    if tine == "rotary":  # the tips turn at rotor_speed_ratio x the forward speed about the moving axis
        tip = lambda t: _posed(motion, placed, t)  # noqa: E731
        a, b = tip(0.01), tip(0.0101)
        axis = lambda t: np.asarray(motion.pivot_m) + [cfg.speed_m_s * t, 0, 0]  # noqa: E731
        r_a, r_b = a - axis(0.01), b - axis(0.0101)
        far = np.argmax(np.linalg.norm(r_a[:, [0, 2]], axis=1))
        angle = np.arccos(np.clip(np.dot(r_a[far, [0, 2]], r_b[far, [0, 2]]) / np.linalg.norm(r_a[far, [0, 2]]) ** 2, -1, 1))
        tip_speed = angle / 1e-4 * np.linalg.norm(r_a[far, [0, 2]])
        assert tip_speed == pytest.approx(cfg.rotor_speed_ratio * cfg.speed_m_s, rel=0.02)


def test_a_tine_from_a_mesh_file_in_mm_is_scaled_and_stands_on_its_lowest_point(tmp_path):
    import trimesh

    m = trimesh.creation.box(extents=(4.0, 4.0, 30.0))  # mm
    m.apply_translation((100.0, 50.0, 40.0))
    m.export(tmp_path / "tooth.stl")
    parts = pickup.tool_parts(pickup.PickupConfig(tine=str(tmp_path / "tooth.stl")))
    v = np.asarray(parts[0][1].vertices)
    assert v[:, 2].min() == pytest.approx(0.0, abs=1e-12) and np.ptp(v[:, 2]) == pytest.approx(0.03)
    with pytest.raises(InputError, match="tine"):
        pickup.PickupConfig(tine=str(tmp_path / "missing.stl"))
    with pytest.raises(InputError, match="working_depth_m"):
        pickup.PickupConfig(preview=True, working_depth_m=0.01)  # 12 mm of soil: 8.7 mm at most


def test_the_default_stop_rule_needs_both_clamps():
    # a protocol without a pull and an anchor clamp (pickup, repose) must not stop, or fail, when bonds break
    from types import SimpleNamespace

    from mulchwarp.protocol import clamps_separated

    assert clamps_separated(SimpleNamespace(spec=SimpleNamespace(pull_clamp=None, anchor_clamp=None), elongation=0.5)) is None


def test_the_preparations_caps_key_their_own_prepared_scene_and_bad_ones_are_refused():
    # a scene prepared with other caps must never be read back for the default (the key would hide the difference)
    base = pickup._prep_key(pickup.PickupConfig())
    assert pickup._prep_key(pickup.PickupConfig(relax_steps=60_000)) != base
    assert pickup._prep_key(pickup.PickupConfig(burial_settle_s=0.9)) != base
    assert pickup._prep_key(pickup.PickupConfig(working_depth_m=0.002)) == base  # the tool is not part of the prepared scene
    for bad in (0.0, 0.005, 11.0, float("nan")):
        with pytest.raises(InputError, match="burial_settle_s"):
            pickup.PickupConfig(burial_settle_s=bad)
    for bad in (-1, 1_000_001, 2.5, True):
        with pytest.raises(InputError, match="relax_steps"):
            pickup.PickupConfig(relax_steps=bad)


class _FakeRelaxSolver:
    """What _relax_film asks of a solver: advance (counted), measure (a film that never comes to rest, or one at rest
    after ``rest_after`` steps) and the damping it sets and gives back."""

    def __init__(self, rest_after=None):
        from types import SimpleNamespace

        self.damping, self.film_substeps, self.soil = 0.0, 4, SimpleNamespace(damping=0.0)
        self.steps, self.rest_after, self.seen = 0, rest_after, []

    def set_damping(self, film, soil):
        self.damping, self.soil.damping = film, soil

    def advance(self, state, control, dt, n):
        self.seen.append((n, self.damping, self.soil.damping, self.film_substeps))
        self.steps += n
        state.time_s += n * dt

    def measure(self, state, control):
        from types import SimpleNamespace

        resting = self.rest_after is not None and self.steps >= self.rest_after
        return SimpleNamespace(kinetic_energy_J=0.0 if resting else 1.0)


@pytest.mark.parametrize("steps, rest_after, taken", [(20_000, None, 20_000), (2_500, None, 2_500), (0, None, 0), (20_000, 3_000, 3_000)])
def test_the_film_relax_takes_its_cap_of_steps_damped_and_stops_once_at_rest(steps, rest_after, taken):
    from types import SimpleNamespace

    model = SimpleNamespace(stable_time_step=lambda: 1e-6, total_mass_kg=1e-5)
    state = SimpleNamespace(time_s=0.0)
    solver = _FakeRelaxSolver(rest_after)
    lines = []
    assert pickup._relax_film(model, solver, state, None, steps, log=lines.append) == taken
    assert solver.steps == taken
    assert all(n <= 1000 and (d, sd, sub) == (0.7, 0.3, 1) for n, d, sd, sub in solver.seen)  # damped, the film in single steps
    assert (solver.damping, solver.soil.damping, solver.film_substeps) == (0.0, 0.0, 4)  # the run's settings given back
    assert lines and ("at rest" in lines[-1]) == (rest_after is not None)
