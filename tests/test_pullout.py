"""Pull-out: a small strip buried in a small bin; the run folder, force balance, depth trend, no penetration."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mulchwarp.protocols import pullout

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(strip_width_m=0.008, buried_length_m=0.016, free_length_m=0.004, base_depth_m=0.004, max_displacement_m=0.004, frames=40)


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mulchwarp-cache"))


def _read_csv(path):
    lines = Path(path).read_text().splitlines()
    return lines[0].split(","), np.array([[float(v) for v in line.split(",")] for line in lines[1:]])


@pytest.fixture(scope="module")
def shallow(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("MULCHWARP_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mulchwarp-cache"))
    out = tmp_path_factory.mktemp("pullout") / "shallow"
    summary = pullout.run(pullout.PulloutConfig(depth_m=0.004, usd_soil_every=2, **SMALL), out_dir=out, progress=False)
    mp.undo()
    return out, summary


def test_pullout_writes_a_run_folder_that_replot_inspect_and_export_read(shallow, tmp_path):
    out, summary = shallow
    for name in ("curve.csv", "summary.json", "curve.png", "top.png", "pullout.usdc", "config.resolved.json"):
        assert (out / name).is_file()
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["peak_force_N"] == summary["peak_force_N"] > 0
    assert summary["outcome"] in ("slid out", "torn", "still in")
    # a strip still in at the largest pull: the message says so in a pull-out's words (not "the maximum elongation")
    assert (summary["outcome"] == "still in") == summary["message"].startswith("pulled 4 mm, the largest pull"), summary["message"]
    from mulchwarp.usd import read_run_usd

    run = read_run_usd(out)
    assert run.soil_pos_m is not None and run.soil_pos_m.shape[1] == (summary["soil_particles"] + 1) // 2  # every 2nd particle
    assert run.frame_count >= 2
    env = {"MULCHWARP_CACHE_DIR": str(Path(str(out)).parent.parent / "mulchwarp-cache")}
    import os

    env = {**os.environ, **env}
    (out / "curve.png").unlink()
    for args in (["replot", str(out)], ["inspect", str(out)], ["export", str(out), "--format", "vtk"]):
        r = subprocess.run([sys.executable, "-m", "mulchwarp", *args], capture_output=True, text=True, cwd=tmp_path, env=env)
        assert r.returncode == 0, r.stderr
        if args[0] == "inspect":  # nothing passed through: inspect says so, with the largest overlap the summary has
            worst = max(summary["contact_check"]["ratios"].values())
            assert summary["contact_check"]["held"] and f"contact check: held (the largest overlap {100 * worst:.3g} % of a radius" in r.stdout, r.stdout
    assert (out / "curve.png").is_file()
    assert sorted((out / "vtk").glob("soil_*.vtu"))


def test_a_replot_builds_the_model_from_the_folders_own_bed_and_settles_nothing(shallow, tmp_path, monkeypatch):
    """After a new version of the code (or `mulchwarp cache --clear`) no prepared scene fits: a replot builds the model
    from the run folder's soil_base.npz and does not pour or bury again (minutes for the pickup), and draws the same
    pictures as the run."""
    import matplotlib.image as mpimg

    from mulchwarp.protocols import replot
    from mulchwarp.soilbed import load_bed

    out, summary = shallow
    folder = tmp_path / "run"
    import shutil

    shutil.copytree(out, folder)
    assert load_bed(folder / "soil_base.npz").positions_m.shape[0] > 0
    drawn = {n: mpimg.imread(folder / n) for n in ("curve.png", "top.png")}
    empty = tmp_path / "empty-cache"
    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(empty))
    monkeypatch.setattr(pullout, "prepared_state", lambda *a, **k: pytest.fail("a replot settled the burial again"))
    monkeypatch.setattr(pullout, "_base_bed", lambda *a, **k: pytest.fail("a replot poured the base again"))
    for n in drawn:
        (folder / n).unlink()
    replot(folder)
    for n, before in drawn.items():
        np.testing.assert_array_equal(mpimg.imread(folder / n), before)
    assert not list(empty.glob("pullout_*"))  # nothing poured or buried into the cache


def test_pullout_forces_balance_and_nothing_passes_through(shallow):
    out, summary = shallow
    header, data = _read_csv(out / "curve.csv")
    pull, hold = data[:, header.index("force_N")], data[:, header.index("force_anchor_N")]
    # quasi-static: the clamp's pull is what the soil and the slot hold, on average over the run
    assert abs(pull.mean() - hold.mean()) < 0.15 * pull.max()
    assert summary["max_soil_film_overlap_ratio"] < 0.1 and summary["max_soil_body_overlap_ratio"] < 0.1
    check = summary["contact_check"]  # the same numbers, judged by the run itself
    assert check["held"] and not check["warnings"]
    assert check["ratios"]["max_soil_film_overlap_ratio"] == summary["max_soil_film_overlap_ratio"]
    assert check["ratios"]["max_soil_body_overlap_ratio"] == summary["max_soil_body_overlap_ratio"]
    boost = summary["film_stable_mass"]  # how often film nodes took a stable mass (the curve's column, summed)
    assert boost["node_steps"] == int(data[:, header.index("film_stable_mass_node_steps")].sum())
    assert 0.0 <= boost["node_steps_fraction"] < 1.0 and boost["max_ratio"] >= 1.0
    # the soil presses on the strip: the normal force on it is about the weight of the cover on both faces
    normal = data[0, header.index("soil_film_normal_force_N")]
    expected = 2 * summary["bulk_density_kg_m3"] * 9.81 * summary["cover_m"] * summary["buried_area_m2"]
    assert 0.5 * expected < normal < 1.5 * expected



def test_the_smoothed_peak_is_the_largest_mean_over_a_millimetre_of_pull(shallow):
    """summary peak_force_smoothed_N: the largest mean of the pull over +- 0.5 mm of displacement (a loop here)."""
    out, summary = shallow
    header, data = _read_csv(out / "curve.csv")
    d, f = data[:, header.index("displacement_m")], data[:, header.index("force_N")]
    w = summary["smoothing_window_m"]
    means = np.array([f[np.abs(d - di) <= 0.5 * w * (1 + 1e-6)].mean() for di in d])  # rows at the edge count
    rng = np.random.default_rng(1)
    x, y = np.sort(rng.uniform(0, 0.01, 300)), rng.normal(size=300)  # irregular rows
    loop = np.array([y[np.abs(x - xi) <= 0.5 * w * (1 + 1e-6)].mean() for xi in x])
    np.testing.assert_allclose(pullout.window_mean(x, y, w), loop, rtol=1e-12, atol=1e-15)
    k = int(np.argmax(means))
    assert summary["peak_force_smoothed_N"] == pytest.approx(means[k], rel=1e-8)  # (curve.csv: 9 significant digits)
    assert summary["displacement_at_smoothed_peak_m"] == pytest.approx(d[k], rel=1e-8)
    assert summary["peak_force_smoothed_N"] <= summary["peak_force_N"]
    assert summary["smoothed_peak_over_theory"] == pytest.approx(means[k] / summary["theory_force_N"], rel=1e-8)
    # the apparent interface friction: the pull over the cover's weight on both faces (2 rho g h A), the raw and the smoothed
    overburden = 2 * summary["bulk_density_kg_m3"] * 9.81 * summary["cover_m"] * summary["buried_area_m2"]
    assert summary["apparent_friction"] == pytest.approx(summary["peak_force_N"] / overburden, rel=1e-12)
    assert summary["smoothed_apparent_friction"] == pytest.approx(means[k] / overburden, rel=1e-8)


def test_a_deeper_strip_holds_harder(shallow, tmp_path):
    _, shallow_summary = shallow
    deep = pullout.run(pullout.PulloutConfig(depth_m=0.012, **SMALL), out_dir=tmp_path / "deep", progress=False, write_usd=False)
    assert deep["cover_m"] > 2 * shallow_summary["cover_m"]
    assert deep["peak_force_N"] > 1.3 * shallow_summary["peak_force_N"]


def test_the_burial_is_shared_by_runs_that_differ_in_film_substeps_only():
    # the burial settles the film in single steps whatever the run's film_substeps (tests/test_film_substeps.py), so
    # the cache key leaves the setting out: --film-substeps 4 starts from the same kept bits as 1, without a new burial
    base = pullout.PulloutConfig(**SMALL)
    assert pullout.PulloutConfig(film_substeps=4, **SMALL).prep_key() == base.prep_key()
    assert pullout.PulloutConfig(depth_m=0.006, **SMALL).prep_key() != base.prep_key()
