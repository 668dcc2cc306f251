"""Resumable runs (mulchwarp.resume): a run killed mid-way and resumed from its checkpoint ends with the same files
as the run that never stopped (curve.csv bytes, the USD's samples, summary.json but its wall times)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import mulchwarp as mw
from mulchwarp import observers
from mulchwarp.cli import main
from mulchwarp.errors import InputError
from mulchwarp.protocols import repose, resume, tensile
from mulchwarp.resume import CHECKPOINT_NAME

SMALL_TENSILE = {"width_m": 0.004, "length_m": 0.012, "speedup": 2000.0, "frames": 60, "usd_every": 3}  # paced (pace_max 8)
SMALL_REPOSE = {"cylinder_diameter_m": 0.016, "fill_height_m": 0.02, "lift_speed_m_s": 0.05, "settle_time_s": 0.15, "frames": 30}
WALL_KEYS = {"wall_time_s", "steps_per_second", "node_steps_per_second", "particle_steps_per_second", "run_folder", "resumed_at_steps"}  # fmt: skip


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mulchwarp-cache"))


class _Killed(BaseException):
    """Stands for a kill: nothing after it runs (no summary, no pictures, no removal of the checkpoint)."""


def _killed_at_row(monkeypatch, row: int):
    """curve.csv's writer raises _Killed at its ``row``-th row, after writing half of that row (a line cut by a kill)."""
    write = observers.CsvObserver.on_row
    seen = {"rows": 0}

    def on_row(self, ctx):
        seen["rows"] += 1
        if seen["rows"] == row:
            self._fh.write("0.125,0.0")  # half a row, as a kill in the middle of a write leaves it
            self._fh.flush()
            raise _Killed()
        write(self, ctx)

    monkeypatch.setattr(observers.CsvObserver, "on_row", on_row)
    return lambda: monkeypatch.setattr(observers.CsvObserver, "on_row", write)


def _without_wall(summary: dict, folder: Path):
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if k not in WALL_KEYS}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v.replace(str(folder), "RUN") if isinstance(v, str) else v

    return strip(summary)


def _same_run(a: Path, b: Path) -> None:
    """Run folders ``a`` (never stopped) and ``b`` (resumed) hold the same run."""
    assert (b / "curve.csv").read_bytes() == (a / "curve.csv").read_bytes()
    sa, sb = (json.loads((p / "summary.json").read_text()) for p in (a, b))
    assert sb["resumed_at_steps"] and "resumed_at_steps" not in sa
    assert _without_wall(sb, b) == _without_wall(sa, a)
    ua, ub = mw.usd.read_run_usd(a), mw.usd.read_run_usd(b)
    assert ub.frame_count == ua.frame_count > 1
    for name in ("time_s", "node_pos_m", "bond_intact", "bond_strain", "soil_pos_m", "body_matrix"):
        assert np.array_equal(getattr(ub, name), getattr(ua, name)), name
    assert not (a / CHECKPOINT_NAME).exists() and not (b / CHECKPOINT_NAME).exists()  # a run that ended drops it


def test_a_killed_paced_tensile_run_resumes_to_the_same_files(tmp_path, monkeypatch):
    cfg = tensile.TensileConfig(**SMALL_TENSILE)
    tensile.run(cfg, out_dir=tmp_path / "a", progress=False, checkpoint_every_s=0)
    undo = _killed_at_row(monkeypatch, 25)
    with pytest.raises(_Killed):
        tensile.run(cfg, out_dir=tmp_path / "b", progress=False, checkpoint_every_s=0)
    undo()
    assert (tmp_path / "b" / CHECKPOINT_NAME).exists() and not (tmp_path / "b" / "summary.json").exists()
    at = mw.resume.read_resume(tmp_path / "b" / CHECKPOINT_NAME, tensile.build(cfg).model).state.step_count
    summary = resume(tmp_path / "b", progress=False, checkpoint_every_s=0)
    assert summary["status"] == "separated"
    assert 0 < at < summary["steps"] and summary["resumed_at_steps"] == [at]  # where it went on
    _same_run(tmp_path / "a", tmp_path / "b")
    rows = np.loadtxt(tmp_path / "b" / "curve.csv", delimiter=",", skiprows=1)
    assert rows[:, -1].max() > 1.0  # the run was paced (load_pace above 1): the pacer's state went on too


def test_a_killed_repose_run_resumes_with_its_stop_rule(tmp_path, monkeypatch):
    """Soil, a moving body and a stop rule with state (when the tube cleared the heap), killed after it cleared."""
    cfg = repose.ReposeConfig(**SMALL_REPOSE)
    repose.run(cfg, out_dir=tmp_path / "a", progress=False)
    assert len(np.loadtxt(tmp_path / "a" / "curve.csv", delimiter=",", skiprows=1)) > 10
    undo = _killed_at_row(monkeypatch, 10)  # the tube cleared the heap at row 8 or 9 (the run stops 150 ms later)
    with pytest.raises(_Killed):
        repose.run(cfg, out_dir=tmp_path / "b", progress=False, checkpoint_every_s=0)
    undo()
    meta = mw.resume.read_meta(tmp_path / "b" / CHECKPOINT_NAME)
    assert meta["stop_rule"]["cleared_at_s"] is not None  # the state a resumed run must go on with
    resume(tmp_path / "b", progress=False)
    _same_run(tmp_path / "a", tmp_path / "b")


def test_sigkill_then_mulchwarp_resume(tmp_path):
    """A real kill -9 of `mulchwarp tensile`, then `mulchwarp resume`: the files of the run that never stopped."""
    args = ["--width-mm", "6", "--length-mm", "18", "--speedup", "20", "--pace-max", "1", "--frames", "60", "--quiet"]
    out = tmp_path / "killed"
    p = subprocess.Popen([sys.executable, "-m", "mulchwarp", "tensile", *args, "--checkpoint-every-s", "0", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while not (out / CHECKPOINT_NAME).exists() or (out / "curve.csv").read_text().count("\n") < 4:
        assert p.poll() is None, p.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=60)
    assert not (out / "summary.json").exists()  # killed mid-run
    assert main(["tensile", *args, "--out", str(tmp_path / "whole")]) == 0
    assert main(["resume", str(out), "--quiet"]) == 0
    _same_run(tmp_path / "whole", out)


def test_resume_refuses_what_cannot_go_on_alike(tmp_path, monkeypatch):
    cfg = tensile.TensileConfig(**SMALL_TENSILE)
    tensile.run(cfg, out_dir=tmp_path / "done", progress=False, write_usd=False)
    with pytest.raises(InputError, match="no checkpoint"):
        resume(tmp_path / "done")
    with pytest.raises(InputError, match="not a run folder"):
        resume(tmp_path)
    undo = _killed_at_row(monkeypatch, 10)
    with pytest.raises(_Killed):
        tensile.run(cfg, out_dir=tmp_path / "b", progress=False, write_usd=False, checkpoint_every_s=0)
    undo()
    from mulchwarp.cli import _describe

    assert f"`mulchwarp resume {tmp_path / 'b'}` goes on" in _describe(tmp_path / "b")  # inspect says so (no USD: a --no-usd run)
    from mulchwarp.runfolder import LOCK_NAME

    (tmp_path / "b" / LOCK_NAME).write_text(str(os.getpid()))  # a live run holds the folder
    with pytest.raises(InputError, match="in use"):
        resume(tmp_path / "b")
    (tmp_path / "b" / LOCK_NAME).unlink()
    monkeypatch.setattr(mw.resume, "code_fingerprint", lambda: "another version")
    with pytest.raises(InputError, match="code .* changed"):
        resume(tmp_path / "b")
    monkeypatch.undo()
    resolved = tmp_path / "b" / "config.resolved.json"
    data = json.loads(resolved.read_text())
    data["dt_s"] *= 1.5  # a setup built again would not make this run
    resolved.write_text(json.dumps(data))
    with pytest.raises(InputError, match="dt_s"):
        resume(tmp_path / "b")


def test_checkpoint_interval_is_checked_before_anything_runs(tmp_path, capsys):
    with pytest.raises(InputError, match="checkpoint_every_s"):
        tensile.run(tensile.TensileConfig(**SMALL_TENSILE), out_dir=tmp_path / "a", checkpoint_every_s=-1.0)
    assert not (tmp_path / "a").exists()
    with pytest.raises(SystemExit):
        main(["tensile", "--checkpoint-every-s", "-5", "--out", str(tmp_path / "b")])
    assert "--checkpoint-every-s" in capsys.readouterr().err
    assert main(["tensile", "--width-mm", "4", "--length-mm", "12", "--speedup", "2000", "--quiet", "--no-usd", "--no-checkpoint",
                 "--out", str(tmp_path / "c")]) == 0  # fmt: skip


def test_a_sweep_trial_a_kill_left_half_done_goes_on_from_its_checkpoint(tmp_path, monkeypatch):
    import dataclasses

    from mulchwarp.resume import RunCheckpointer
    from mulchwarp.sweep import run_trial

    monkeypatch.setattr(RunCheckpointer, "due", lambda self: True)  # a checkpoint at every row (the default is every 60 s)
    config = dataclasses.asdict(tensile.TensileConfig(**SMALL_TENSILE))
    whole = run_trial("tensile", config, str(tmp_path / "whole"))
    assert whole["status"] == "separated" and "resumed_at_steps" not in whole["summary"]
    undo = _killed_at_row(monkeypatch, 25)
    with pytest.raises(_Killed):  # the sweep's worker died with its trial
        run_trial("tensile", config, str(tmp_path / "trial"))
    undo()
    again = run_trial("tensile", config, str(tmp_path / "trial"))  # the rerun of the sweep
    assert again["status"] == "separated" and again["summary"]["resumed_at_steps"]
    _same_run(tmp_path / "whole", tmp_path / "trial")


def test_a_run_whose_reference_curve_is_gone_resumes_with_a_warning(tmp_path, monkeypatch, caplog):
    import shutil

    cfg = tensile.TensileConfig(**SMALL_TENSILE)
    tensile.run(cfg, out_dir=tmp_path / "a", progress=False)
    ref = tmp_path / "measured.csv"
    shutil.copy(tmp_path / "a" / "curve.csv", ref)  # a curve of the same test stands in for a measured one
    undo = _killed_at_row(monkeypatch, 25)
    with pytest.raises(_Killed):
        tensile.run(cfg, out_dir=tmp_path / "b", reference=str(ref), progress=False, checkpoint_every_s=0)
    undo()
    ref.unlink()
    with caplog.at_level("WARNING", logger="mulchwarp"):
        summary = resume(tmp_path / "b", progress=False, checkpoint_every_s=0)
    assert summary["status"] == "separated" and summary["resumed_at_steps"]
    assert any(f"reference {ref} is gone" in r.getMessage() for r in caplog.records)


def test_a_sweep_trial_whose_checkpoint_cannot_go_on_runs_again_from_its_start(tmp_path, monkeypatch):
    import dataclasses

    import mulchwarp.resume
    from mulchwarp.resume import RunCheckpointer
    from mulchwarp.sweep import run_trial

    monkeypatch.setattr(RunCheckpointer, "due", lambda self: True)
    config = dataclasses.asdict(tensile.TensileConfig(**SMALL_TENSILE))
    undo = _killed_at_row(monkeypatch, 25)
    with pytest.raises(_Killed):
        run_trial("tensile", config, str(tmp_path / "trial"))
    undo()
    monkeypatch.setattr(mulchwarp.resume, "code_fingerprint", lambda: "another version of the code")
    again = run_trial("tensile", config, str(tmp_path / "trial"))
    assert again["status"] == "separated", again["message"]
    assert "resumed_at_steps" not in again["summary"]  # refused to go on (the code changed): it ran from its start


_BLAS = "from mulchwarp.resume import blas_cores as b, code_fingerprint as f; print(b()['numpy'], b()['scipy'], f())"


def test_the_fingerprint_holds_the_kernels_openblas_chose(under_openblas_kernels):
    """OpenBLAS picks its kernels by the CPU, and host-side linear algebra follows them in its last bits (the static solve a
    tensile summary reports; the film's step until it was rounded: docs/soil.md, "OpenBLAS's kernels"): a run begun under
    one set does not resume under another, nor does a scene prepared under one load under another. Two sets any x86-64
    CPU of the last decade runs, forced by OPENBLAS_CORETYPE."""
    got = {}
    for core, words in under_openblas_kernels(_BLAS).items():
        numpy_core, scipy_core, fingerprint = words[-3:]
        assert numpy_core == scipy_core == core
        got[core] = fingerprint
    assert got["Nehalem"] != got["Sandybridge"]
