"""Tensile and tear protocols on small specimens: outputs, quasi-static insensitivity, CLI = scene, bad flags."""

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mulchwarp.protocols import tear, tensile
from mulchwarp.calibration import model_pull_stiffness
import mulchwarp as mw
from mulchwarp.config import config_from_dict

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--width-mm", "4", "--length-mm", "12", "--speedup", "2000", "--frames", "60", "--usd-every", "3", "--quiet"]
TENSILE_COLUMNS = ["time_s", "displacement_m", "elongation", "force_N", "force_anchor_N", "broken_bonds",
                   "kinetic_energy_J", "elastic_energy_J"]  # fmt: skip


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_small_tensile_run_writes_every_output(tmp_path):
    """A small strip runs to separation and leaves curve.csv, summary.json, plots, USD, resolved config."""
    cfg = tensile.TensileConfig(width_m=0.004, length_m=0.012, speedup=2000.0, frames=80, usd_every=2)
    ref = tmp_path / "real.csv"
    ref.write_text("displacement_mm,force_N\n0,0\n5,0.05\n10,0.1\n20,0.0\n")
    summary = tensile.run(cfg, out_dir=tmp_path / "run", reference=ref, progress=False)
    out = tmp_path / "run"
    for name in ("curve.csv", "summary.json", "curve.png", "morphology.png", "width.png", "tensile.usdc", "config.resolved.json"):
        assert (out / name).is_file(), name
    header, data = _read_csv(out / "curve.csv")
    assert [h for h in header if h in TENSILE_COLUMNS] == TENSILE_COLUMNS
    assert summary["status"] == "separated"
    assert json.loads((out / "summary.json").read_text())["peak_force_N"] == summary["peak_force_N"]
    for key in ("initial_stiffness_N_per_m", "peak_force_N", "displacement_at_peak_m", "elongation_at_first_break",
                "elongation_at_separation", "first_break_position", "min_width_ratio_at_peak", "bond_law", "steps",
                "steps_per_second", "device", "quasi_static", "inputs", "reference"):  # fmt: skip
        assert key in summary, key
    assert summary["bond_law"]["compression"] is False
    assert 0.0 <= summary["first_break_position"]["along"] <= 1.0
    # the peak force is the largest force in the curve; the break makes the force drop to ~0
    assert summary["peak_force_N"] == pytest.approx(data[:, header.index("force_N")].max())
    assert abs(data[-1, header.index("force_N")]) < 0.05 * summary["peak_force_N"]
    assert summary["reference"]["peak_force_N"] == pytest.approx(0.1)
    assert "rms_force_error_N" in summary["reference"]
    # the pictures can be redrawn from the run folder alone
    from mulchwarp.cli import main

    for name in ("curve.png", "morphology.png"):
        (out / name).unlink()
    assert main(["replot", str(out)]) == 0
    assert (out / "curve.png").is_file() and (out / "morphology.png").is_file()


def test_initial_stiffness_matches_static_solve_of_the_clamped_lattice(tmp_path):
    """The summary's initial stiffness (tension-only, dynamic pull) agrees with the static solve of the same lattice within 3%."""
    cfg = tensile.TensileConfig(width_m=0.008, length_m=0.024, max_elongation=0.03, frames=60)
    setup = tensile.build(cfg)
    from mulchwarp.protocol import initial_stiffness, run_protocol

    result = run_protocol(setup.spec, tmp_path, progress=False)
    k0 = initial_stiffness(result.column("displacement_m"), result.column("force_N"), result.column("elongation"))
    static = model_pull_stiffness(setup.model, "fixed", "moving")["stiffness_N_per_m"]
    assert abs(k0 / static - 1.0) < 0.03


@pytest.mark.parametrize("pace_max", [1.0, 8.0])
def test_a_run_to_its_maximum_elongation_stops_there_not_at_the_next_frame(tmp_path, pace_max):
    """The last chunk ends at max_elongation: within one step of it (one paced step where the load is paced), and at
    the planned step count where it is not. (It went on to the next row past it: 28 steps too many at constant speed
    here, and 14 % of the elongation too far when paced.)"""
    from mulchwarp.protocol import planned_steps, run_protocol

    cfg = tensile.TensileConfig(width_m=0.006, length_m=0.018, max_elongation=0.03 if pace_max == 1.0 else 0.3, frames=7, pace_max=pace_max)
    setup = tensile.build(cfg)
    spec = setup.spec
    r = run_protocol(spec, tmp_path, progress=False)
    assert r.status == "max_elongation"
    elongation, pace = r.column("elongation"), r.column("load_pace")
    one_step = spec.separation_speed_m_s * spec.dt_s / spec.gauge_length_m
    assert spec.max_elongation <= elongation[-1] < spec.max_elongation + pace[-1] * one_step
    if pace_max == 1.0:
        assert r.steps == planned_steps(spec)
    else:
        assert pace[-1] > 2.0  # the load was paced to the end


def test_speedup_halving_and_doubling_changes_initial_stiffness_under_2_percent(tmp_path):
    """Quasi-static loading: speed-up 25, 50, 100 give the same initial stiffness within 2%."""
    from mulchwarp.protocol import initial_stiffness, run_protocol

    k = {}
    for s in (25.0, 50.0, 100.0):
        cfg = tensile.TensileConfig(width_m=0.006, length_m=0.018, speedup=s, max_elongation=0.03, frames=60)
        setup = tensile.build(cfg)
        r = run_protocol(setup.spec, tmp_path / str(s), progress=False)
        k[s] = initial_stiffness(r.column("displacement_m"), r.column("force_N"), r.column("elongation"))
    assert abs(k[25.0] / k[50.0] - 1) < 0.02
    assert abs(k[100.0] / k[50.0] - 1) < 0.02


def _run(args, cwd):
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_scene_script_and_cli_give_the_same_result(tmp_path):
    """scenes/tensile_gbt13022.py and `mulchwarp tensile` with the same flags write identical curves (bit for bit)."""
    a = _run([str(ROOT / "scenes" / "tensile_gbt13022.py"), *TINY, "--out", str(tmp_path / "scene")], tmp_path)
    assert a.returncode == 0, a.stderr
    b = _run(["-m", "mulchwarp", "tensile", *TINY, "--out", str(tmp_path / "cli")], tmp_path)
    assert b.returncode == 0, b.stderr
    assert (tmp_path / "scene" / "curve.csv").read_bytes() == (tmp_path / "cli" / "curve.csv").read_bytes()
    assert "initial stiffness" in b.stdout
    c = _run(["-m", "mulchwarp", "inspect", str(tmp_path / "cli")], tmp_path)
    assert c.returncode == 0 and "frames:" in c.stdout
    # inspect reads the folder's own files too: how the run ended and its headline results, as summary.json has them
    summary = json.loads((tmp_path / "cli" / "summary.json").read_text())
    assert f"ended: {summary['status']} ({summary['message']})" in c.stdout
    assert f"peak_force_N {summary['peak_force_N']:.6g}" in c.stdout and c.stdout.count("protocol:") == 1
    # ... and so a run folder without a USD (--no-usd, a sweep trial) is inspected, not refused
    d = _run(["-m", "mulchwarp", "tensile", *TINY, "--no-usd", "--no-pictures", "--out", str(tmp_path / "bare")], tmp_path)
    assert d.returncode == 0, d.stderr
    e = _run(["-m", "mulchwarp", "inspect", str(tmp_path / "bare")], tmp_path)
    assert e.returncode == 0, e.stderr
    rows = len((tmp_path / "bare" / "curve.csv").read_text().splitlines()) - 1
    assert "protocol: tensile" in e.stdout and f"curve.csv: {rows} rows" in e.stdout and "USD: none" in e.stdout
    assert _run(["-m", "mulchwarp", "inspect", str(tmp_path)], tmp_path).returncode == 2  # not a run folder: an error


def test_puncture_scene_runs_replots_and_inspects(tmp_path):
    """scenes/puncture_astm_f1306.py runs a small opening; replot and inspect work on its folder; the probe is in the USD."""
    args = ["--opening-mm", "8", "--speedup", "2000", "--frames", "40", "--quiet", "--animate", "--out", str(tmp_path / "p")]
    r = _run([str(ROOT / "scenes" / "puncture_astm_f1306.py"), *args], tmp_path)
    assert r.returncode == 0, r.stderr
    for name in ("curve.csv", "summary.json", "curve.png", "membrane.png", "side.png", "top.png", "puncture.usdc", "config.resolved.json",
                 "animation.gif"):  # fmt: skip
        assert (tmp_path / "p" / name).is_file()
    header, data = _read_csv(tmp_path / "p" / "curve.csv")
    for col in ("probe_force_z_N", "probe_contacts", "max_penetration_m", "force_anchor_N"):
        assert col in header
    assert data[:, header.index("probe_force_z_N")].max() > 0  # the film pushes the probe up
    for name in ("side.png", "membrane.png", "animation.gif"):
        (tmp_path / "p" / name).unlink()
    assert _run(["-m", "mulchwarp", "replot", "--animate", str(tmp_path / "p")], tmp_path).returncode == 0
    assert all((tmp_path / "p" / name).is_file() for name in ("side.png", "membrane.png", "animation.gif"))
    summary = json.loads((tmp_path / "p" / "summary.json").read_text())
    shown = _run(["-m", "mulchwarp", "inspect", str(tmp_path / "p")], tmp_path)  # its headline: ASTM F1306's results
    assert shown.returncode == 0 and f"results: max_force_N {summary['max_force_N']:.6g}, displacement_at_max_force_m " in shown.stdout, shown.stdout
    from mulchwarp.usd import read_run_usd

    run = read_run_usd(tmp_path / "p")  # the probe's poses come back from the USD: it moves down
    assert run.body_matrix is not None and run.body_matrix[-1, 0, 2, 3] < run.body_matrix[0, 0, 2, 3]
    from pxr import Usd

    stage = Usd.Stage.Open(str(tmp_path / "p" / "puncture.usdc"))
    assert stage.GetPrimAtPath("/Run/Bodies/probe/Mesh")
    xf = stage.GetPrimAtPath("/Run/Bodies/probe").GetAttribute("xformOp:transform")
    assert len(xf.GetTimeSamples()) >= 2


def test_tear_scene_runs(tmp_path):
    """scenes/trouser_tear_gbt16578.py runs a tiny specimen and writes its run folder."""
    args = ["--width-mm", "8", "--length-mm", "16", "--slit-mm", "8", "--clamp-mm", "3", "--speedup", "2000",
            "--frames", "40", "--max-elongation", "1.5", "--quiet", "--out", str(tmp_path / "tear")]  # fmt: skip
    r = _run([str(ROOT / "scenes" / "trouser_tear_gbt16578.py"), *args], tmp_path)
    assert r.returncode == 0, r.stderr
    for name in ("curve.csv", "summary.json", "curve.png", "tear_path.png", "morphology.png", "tear.usdc"):
        assert (tmp_path / "tear" / name).is_file()
    (tmp_path / "tear" / "tear_path.png").unlink()
    r = _run(["-m", "mulchwarp", "replot", str(tmp_path / "tear")], tmp_path)
    assert r.returncode == 0 and (tmp_path / "tear" / "tear_path.png").is_file(), r.stderr
    header, _ = _read_csv(tmp_path / "tear" / "curve.csv")
    for col in ("time_s", "displacement_m", "elongation", "force_N", "broken_bonds", "torn_length_m", "kinetic_energy_J", "elastic_energy_J"):
        assert col in header


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--speed-mm-min", "-5"], "--speed-mm-min: must be > 0"),
        (["--width-mm", "0.5"], "width_m = 0.0005 m is smaller than one cell"),
        (["--topology", "hexagonal"], "topology must be one of"),
        (["--damping", "1.5"], "damping must be in"),
        (["--dt-s", "1e-3"], "above the stable limit"),
        (["--device", "gpu7"], "device 'gpu7' is not available"),
        (["--speedup", "nan"], "--speedup: must be a number, got NaN"),
    ],
)
def test_bad_flags_give_clear_errors(tmp_path, flags, message):
    """Bad flags exit non-zero with a message that names the parameter, and no traceback."""
    r = _run(["-m", "mulchwarp", "tensile", *flags, "--quiet", "--out", str(tmp_path / "x")], tmp_path)
    assert r.returncode == 2
    assert message in r.stderr
    assert "Traceback" not in r.stderr


def test_config_file_unknown_key_and_units(tmp_path):
    """TOML configs: unit-suffixed keys convert to SI, unknown keys are refused with the allowed list."""
    good = tmp_path / "good.toml"
    good.write_text('width_mm = 10\nlength_mm = 30\npull_speed_mm_min = 100\nyoungs_modulus_MPa = 7.0\ntopology = "asymmetric"\n')
    from mulchwarp.config import load_config

    cfg = load_config(tensile.TensileConfig, good)
    assert cfg.width_m == pytest.approx(0.01) and cfg.pull_speed_m_s == pytest.approx(0.1 / 60)
    assert cfg.youngs_modulus_Pa == pytest.approx(7e6) and cfg.topology == "asymmetric"
    bad = tmp_path / "bad.toml"
    bad.write_text("width_mm = 10\nwidht_m = 0.01\n")
    r = _run(["-m", "mulchwarp", "tensile", "--config", str(bad), "--quiet"], tmp_path)
    assert r.returncode == 2 and "unknown key 'widht_m' (did you mean 'width_m'?)" in r.stderr and "Traceback" not in r.stderr
    from mulchwarp.protocols.pullout import PulloutConfig

    # a near name, written with the key's own unit suffix; a flag's short name inside a field's; nothing near: no hint
    for key, meant in (("width_mm", "'strip_width_mm'"), ("soil_rolling", "'soil_rolling_friction'"), ("dept_mm", "'depth_mm'")):
        with pytest.raises(mw.InputError, match=rf"unknown key '{key}' \(did you mean {meant}[ ?]"):
            config_from_dict(PulloutConfig, {key: 1.0})
    with pytest.raises(mw.InputError, match=r"unknown key 'bogus'; allowed keys"):
        config_from_dict(PulloutConfig, {"bogus": 1.0})
    spec = tmp_path / "sweep.toml"
    spec.write_text('protocol = "tensile"\nsed = [0, 1]\n')
    from mulchwarp.sweep import load_sweep_spec

    with pytest.raises(mw.InputError, match=r"unknown keys 'sed' \(did you mean 'seeds'"):
        load_sweep_spec(spec)
    from mulchwarp.sweep import expand_trials

    spec.write_text('protocol = "puncture"\n[base]\nopening_mm = 8\n[grid]\nprobe_diameter_mm = [1.0, 3.2]\n')
    with pytest.raises(mw.InputError, match=r"sweep.toml \(base\): unknown key 'opening_mm' \(did you mean .*'opening_diameter_mm'"):
        expand_trials(load_sweep_spec(spec))  # the [base] key named as the base's, not as the first trial's
    with pytest.raises(Exception, match="given twice"):
        config_from_dict(tensile.TensileConfig, {"width_m": 0.01, "width_mm": 10})
    from mulchwarp.protocols.pickup import PickupConfig

    assert config_from_dict(PickupConfig, {"speed_km_h": 7.2}).speed_m_s == pytest.approx(2.0)  # km/h at the edge, m/s inside


def test_small_tear_starts_at_the_slit_tip_and_torn_length_grows(tmp_path):
    """Default (compression) bonds: the tear starts at the slit tip and the torn-length column is the failure record's.

    Where the crack then runs is a bifurcation of the paper's brittle law (docs/tear.md: this specimen tears straight
    at some speed-ups and steps and turns at others), so the path is checked with the cohesive law below."""
    cfg = tear.TearConfig(width_m=0.02, length_m=0.04, slit_length_m=0.02, clamp_length_m=0.008, speedup=400.0,
                          frames=150, max_elongation=4.5, usd_every=10)  # fmt: skip
    summary = tear.run(cfg, out_dir=tmp_path / "tear", write_usd=False, progress=False)
    header, data = _read_csv(tmp_path / "tear" / "curve.csv")
    torn = data[:, header.index("torn_length_m")]
    assert np.all(np.diff(torn) >= 0.0)
    # the column agrees with the failure record: at each row, the farthest bond broken by then, beyond the tip
    setup = tear.build(cfg)
    from mulchwarp.protocol import run_protocol

    res = run_protocol(setup.spec, tmp_path / "again", progress=False)
    broken_step = res.final_state.bond_broken_step.numpy()
    mid_x = setup.film.node_pos_m[setup.film.bond_nodes].mean(axis=1)[:, 0] - cfg.slit_length_m
    steps = np.round(res.column("time_s") / setup.spec.dt_s).astype(np.int64)
    expect = [max(0.0, mid_x[(broken_step >= 0) & (broken_step < n)].max()) if ((broken_step >= 0) & (broken_step < n)).any() else 0.0
              for n in steps]  # fmt: skip
    np.testing.assert_allclose(res.column("torn_length_m"), expect, atol=1e-12)
    assert torn[-1] >= 0.004  # the tear has advanced at least 4 mm past the tip
    first = summary["first_break"]["rest_midpoint_m"]
    assert abs(first[0] - 0.02) <= 0.002 and abs(first[1] - 0.01) <= 0.002  # at the slit tip
    assert summary["force_drops"] >= 2


@pytest.mark.parametrize("speedup", [100.0, 400.0])
def test_small_cohesive_tear_runs_along_the_slit_at_any_speedup(tmp_path, speedup):
    """With the cohesive law the crack runs along the slit line to the far end, at a speed-up where the paper's law
    tears straight (100) and at one where it turns (400; docs/tear.md)."""
    cfg = tear.TearConfig(width_m=0.02, length_m=0.04, slit_length_m=0.02, clamp_length_m=0.008, speedup=speedup, frames=150,
                          max_elongation=4.5, bond_law="cohesive", cohesive_strength_Pa=5e6, fracture_energy_J_m2=2e4)  # fmt: skip
    summary = tear.run(cfg, out_dir=tmp_path / "tear", write_usd=False, progress=False)
    assert summary["tear_completed"] and summary["final_torn_length_m"] >= 0.019
    assert summary["max_tear_deviation_m"] <= 0.001  # within one spacing of the slit line, all the way


def test_count_force_drops_on_a_synthetic_saw_tooth():
    """count_force_drops counts each fall of a saw-tooth, not the noise below the threshold."""
    t = np.linspace(0.0, 10.0, 2000, endpoint=False)
    saw = 1.0 + 0.1 * (t % 1.0)  # 10 teeth, 9 falls of 0.1 inside the range
    assert tear.count_force_drops(saw) == 9
    noisy = saw + 0.001 * np.sin(300 * t)
    assert tear.count_force_drops(noisy) == 9
    assert tear.count_force_drops(np.linspace(0, 1, 50)) == 0


def test_diverging_run_stops_with_a_message_and_keeps_its_outputs(tmp_path, monkeypatch):
    """A run that diverges stops, says so in the summary, and its CSV and USD stay readable."""
    import mulchwarp as mw
    from mulchwarp.usd import read_run_usd

    real_measure = mw.Solver.measure
    calls = {"n": 0}

    def measure(self, state, *args, **kw):
        calls["n"] += 1
        if calls["n"] == 12:
            raise mw.DivergenceError("simulation diverged: non-finite positions at step 1234 (test)", 1234)
        return real_measure(self, state, *args, **kw)

    monkeypatch.setattr(mw.Solver, "measure", measure)
    cfg = tensile.TensileConfig(width_m=0.004, length_m=0.012, speedup=2000.0, frames=60, usd_every=1)
    summary = tensile.run(cfg, out_dir=tmp_path / "run", progress=False)
    assert summary["status"] == "diverged" and "step 1234" in summary["message"]
    header, data = _read_csv(tmp_path / "run" / "curve.csv")
    assert data.shape[0] == 11
    assert read_run_usd(tmp_path / "run").frame_count >= 1
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "diverged"


@pytest.mark.parametrize("command", [[], ["tensile"], ["tear"], ["inspect"], ["replot"]])
def test_help_works(command, capsys):
    """Every command's --help prints and exits 0."""
    from mulchwarp.cli import main

    with pytest.raises(SystemExit) as info:
        main([*command, "--help"])
    assert info.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_benchmark_runs(tmp_path):
    """tools/bench.py runs a tiny case and prints its table row."""
    r = _run([str(ROOT / "tools" / "bench.py"), "--sizes", "300", "--seconds", "0.2", "--devices", "cpu"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "steps/s" in r.stdout and "\ncpu " in r.stdout


def test_benchmark_numba_reference_row_or_a_clear_refusal(tmp_path):
    """``--reference numba`` adds the hand-written loop's steps/s and says it is the same step; without numba it says how to get it."""
    import importlib.util

    r = _run([str(ROOT / "tools" / "bench.py"), "--sizes", "300", "--seconds", "0.2", "--devices", "cpu", "--reference", "numba"], tmp_path)
    if importlib.util.find_spec("numba") is None:
        assert r.returncode == 2 and "numba is not installed" in r.stderr and ".[bench]" in r.stderr
    else:
        assert r.returncode == 0, r.stderr
        row = [ln for ln in r.stdout.splitlines() if ln.startswith("cpu ")]
        assert len(row) == 1 and row[0].split()[-1] == "yes"


def test_benchmark_protocol_mode_times_a_whole_run(tmp_path):
    """``--protocol`` runs the command as a user would and reports its steps from the run's own summary."""
    small = "--width-mm 4 --length-mm 12 --speedup 2000 --frames 20 --no-usd"
    r = _run([str(ROOT / "tools" / "bench.py"), "--protocol", "tensile", "--protocol-args", small], tmp_path)
    assert r.returncode == 0, r.stderr
    row = [ln for ln in r.stdout.splitlines() if ln.startswith("tensile ")]
    assert len(row) == 1
    steps = int(row[0].split()[-4])
    assert steps > 100 and row[0].rstrip().endswith("cpu")
    bad = _run([str(ROOT / "tools" / "bench.py"), "--protocol", "nope"], tmp_path)
    assert bad.returncode == 2 and "unknown" in bad.stderr


LAW_FLAGS = {
    "elastic": [],
    "elastoplastic": ["--bond-law", "elastoplastic", "--yield-strain", "0.2", "--hardening-ratio", "0.1", "--break-strain", "1.5"],
    "viscoelastic": ["--bond-law", "viscoelastic", "--damping-time-s", "2e-6", "--maxwell-ratio", "0.5", "--maxwell-time-s", "1e-3"],
    "anisotropic+weibull": ["--td-stiffness-ratio", "0.7", "--td-strength-ratio", "0.8", "--weibull-modulus", "6", "--seed", "2"],
}


@pytest.mark.parametrize("law", sorted(LAW_FLAGS))
@pytest.mark.parametrize("command", ["tensile", "tear"])
def test_every_law_runs_in_both_protocols(tmp_path, law, command):
    """Each bond law and modifier runs in both protocols from the CLI and is recorded in the summary."""
    from mulchwarp.cli import main

    size = (["--width-mm", "4", "--length-mm", "12"] if command == "tensile"
            else ["--width-mm", "8", "--length-mm", "16", "--slit-mm", "8", "--clamp-mm", "3", "--max-elongation", "2"])  # fmt: skip
    out = tmp_path / "run"
    args = [command, *size, "--speedup", "1000", "--frames", "40", "--no-usd", "--quiet", "--out", str(out), *LAW_FLAGS[law]]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["bond_law"]["name"] == ("elastic" if "+" in law else law)
    assert summary["status"] in ("separated", "max_elongation")
    assert summary["steps"] > 0
    # the flags reached the model: rebuild it from the run folder's resolved config
    protocol = tensile.PROTOCOL if command == "tensile" else tear.PROTOCOL
    resolved = json.loads((out / "config.resolved.json").read_text())
    model = protocol.build(config_from_dict(protocol.config_cls, resolved["config"])).model
    if "+" in law:
        d = model.bond_direction_np
        along_x, along_y = np.abs(d[:, 0]) > 0.99, np.abs(d[:, 1]) > 0.99
        assert model.bond_stiffness_np[along_y].mean() < 0.9 * model.bond_stiffness_np[along_x].mean()  # E_TD = 0.7 E_MD
        f = model.bond_break_force_np[along_x]
        assert f.std() / f.mean() > 0.1  # Weibull m = 6 scatter (0 without it)
    else:
        assert np.ptp(model.bond_stiffness_np) == 0.0


def test_example_config_is_the_default():
    """scenes/tensile_paper.toml, with its units converted, equals the default TensileConfig."""
    from mulchwarp.config import load_config

    cfg = load_config(tensile.TensileConfig, ROOT / "scenes" / "tensile_paper.toml")
    default = tensile.TensileConfig()
    for f in dataclasses.fields(default):
        a, b = getattr(cfg, f.name), getattr(default, f.name)
        assert a == pytest.approx(b, rel=1e-12) if isinstance(b, float) else a == b, f.name


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    lines, out, buf = text.splitlines(), [], ""
    for line in lines:
        if not line.startswith("    "):
            buf = ""
            continue
        body = line.strip()
        if buf:
            body = buf + " " + body
            buf = ""
        if body.endswith("\\"):
            buf = body[:-1].strip()
            continue
        cmd = body.split("#")[0].split("&&")[-1].strip()
        cmd = cmd.removeprefix(".venv/bin/")
        if cmd.startswith("mulchwarp ") and cmd.split()[1] in ("tensile", "tear"):
            out.append(cmd)
    return out


@pytest.mark.parametrize("command", _readme_commands())
def test_every_readme_command_runs_on_a_small_film(tmp_path, command):
    """Each `mulchwarp tensile|tear ...` line of README.md runs (same flags, on a small specimen, few frames)."""
    import shlex

    from mulchwarp.cli import main

    args = shlex.split(command)[1:]
    small = (["--width-mm", "4", "--length-mm", "12"] if args[0] == "tensile"
             else ["--width-mm", "8", "--length-mm", "16", "--slit-mm", "8", "--clamp-mm", "3", "--max-elongation", "2"])  # fmt: skip
    if "--reference" in args:
        i = args.index("--reference")
        (tmp_path / args[i + 1]).write_text("displacement_mm,force_N\n0,0\n10,0.5\n20,0.1\n")
        args[i + 1] = str(tmp_path / args[i + 1])
    if "--config" in args:
        i = args.index("--config")
        args[i + 1] = str(ROOT / args[i + 1])
    rc = main([*args, *small, "--speedup", "1000", "--frames", "40", "--no-usd", "--quiet", "--out", str(tmp_path / "run")])
    if "cuda:0" in args and not __import__("warp").is_cuda_available():
        assert rc == 2  # a clear "not available" error on a CPU-only machine
    else:
        assert rc == 0
        assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] in ("separated", "max_elongation")
