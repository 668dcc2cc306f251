"""Resumable runs: a protocol run keeps a checkpoint in its run folder and goes on from it after a kill.

Every ``checkpoint_every_s`` seconds of wall time (default 60), between two ``advance`` calls,
:func:`mulchwarp.protocol.run_protocol` writes ``resume.ckpt.npz`` into the run folder, atomically:

* the whole State and the Control's drive velocities (:mod:`mulchwarp.checkpoint`);
* the step schedule's own state (:class:`RunProgress`: the loading clock, the next output row,
  the stop rule's verdict so far), the load pacer's and the stop rule's;
* the rows so far, the kept frames (for the pictures and the USD), and curve.csv's length.

``mulchwarp resume RUN_FOLDER`` (:func:`mulchwarp.protocols.resume`) builds the same setup from
config.resolved.json, loads the checkpoint and goes on. curve.csv is cut back to its length at
the checkpoint and continued, the USD is written again from the kept frames, and the run ends
as the run that never stopped would have: curve.csv, the USD's samples and summary.json are the
same bits on CPU (the wall times aside; summary.json says where it was resumed). A run that
ends (done, separated, diverged) removes its checkpoint; an interrupted or killed one keeps it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from pathlib import Path

import numpy as np

from .errors import InputError
from .observers import Frame

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "resume.ckpt.npz"
DEFAULT_EVERY_S = 60.0
KIND = "mulchwarp run checkpoint 1"


BIT_PACKAGES = ("warp-lang", "numpy", "scipy", "trimesh")  # the packages a run's bits depend on (besides mulchwarp)


def package_versions() -> dict:
    """Python's and :data:`BIT_PACKAGES`' versions: a run's bits follow them (a fresh install may get newer ones)."""
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in BIT_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def cpu_description() -> str:
    """The CPU a run ran on: Warp compiles its CPU kernels for it and NumPy picks its SIMD code by it, so a run's bits
    on ``cpu`` may follow it (docs/soil.md, "Another CPU")."""
    import platform

    info = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key in ("model name", "cpu family", "model", "flags") and key not in info:
                info[key] = value.strip()
    except OSError:
        return platform.processor() or platform.machine()
    flags = set(info.get("flags", "").split())
    simd = [f for f in ("avx512f", "avx2", "fma", "avx", "sse4_2", "neon", "asimd") if f in flags]
    return f"{info.get('model name', platform.machine())} (family {info.get('cpu family', '?')} model {info.get('model', '?')}; {' '.join(simd)})"


def blas_cores() -> dict:
    """The CPU kernels NumPy's and SciPy's OpenBLAS chose ({"numpy": "Haswell", "scipy": "Haswell"}; None where it is not
    an OpenBLAS of the wheels, whose library this cannot ask). OpenBLAS picks them by the CPU (``OPENBLAS_CORETYPE``
    overrides), and host-side linear algebra follows them in its last bits: the film's stable step did until round 2
    session 33 rounded its eigenvalue to 20 bits (on one AMD EPYC the default tear took 149,130 steps with the Haswell
    kernels and 149,161 with the SkylakeX ones: docs/soil.md, "OpenBLAS's kernels"); the tensile test's static solve
    (SciPy's spsolve and L-BFGS-B, on OpenBLAS), which its summary reports, still does."""
    import ctypes
    import glob
    import importlib

    out = {}
    for name, symbol in (("numpy", "scipy_openblas_get_corename64_"), ("scipy", "scipy_openblas_get_corename")):
        out[name] = None
        try:
            root = Path(importlib.import_module(name).__file__).parent
            for lib in sorted(glob.glob(str(root.parent / f"{name}.libs" / "*openblas*"))):
                fn = getattr(ctypes.CDLL(lib), symbol, None)  # the library NumPy / SciPy loaded (one copy per process)
                if fn is not None:
                    fn.restype = ctypes.c_char_p
                    out[name] = fn().decode()
                    break
        except (ImportError, OSError, AttributeError, TypeError, UnicodeDecodeError):
            pass
    return out


def code_fingerprint() -> str:
    """A hash of mulchwarp's and its kernels' source, :func:`package_versions`, :func:`cpu_description` and
    :func:`blas_cores`: a run resumes bit for bit only under the code, the packages and the CPU (and the kernels its
    OpenBLAS chose there) that began it."""
    from . import kernels

    machine = {**package_versions(), "cpu": cpu_description(), "blas": blas_cores()}
    h = hashlib.sha256(json.dumps(machine, sort_keys=True).encode())
    for tag, root in (("mulchwarp", Path(__file__).parent), ("kernels", Path(kernels.__file__).parent)):
        for f in sorted(root.rglob("*.py")):
            if tag == "mulchwarp" and f.is_relative_to(root / "kernels"):
                continue  # an installed package holds its kernels here: hashed once, as kernels
            h.update(f"{tag}/{f.relative_to(root).as_posix()}".encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:20]


@dataclasses.dataclass
class RunProgress:
    """The step schedule's own state between two rows: with the State, all a resumed run needs to go on alike."""

    status: str
    message: str
    first_break: dict | None = None
    separation_elongation: float | None = None
    stop_at_step: int | None = None  # the step the run ends at, once the stop rule fired (its tail)
    broken_prev: int = 0
    next_regular_step: int = 0  # the loading clock of the next regular row
    peak_force: float = 0.0
    clock: float = 0.0  # the loading clock: steps at the spec's speed
    disp: float = 0.0  # the loading displacement [m]
    t_prev: float = 0.0  # the time of the previous row [s] (paced runs)
    regular_rows: int = 0


def _pacer_state(pacer) -> dict:
    return {k: getattr(pacer, k) for k in ("factor", "approaching", "approach_end_m") if hasattr(pacer, k)}


def _stop_rule_state(rule) -> dict:
    """A stop rule that keeps state between rows says so with ``resume_state()`` / ``restore_state(dict)``."""
    fn = getattr(rule, "resume_state", None)
    return dict(fn()) if fn is not None else {}


def _pack_frames(frames: list) -> dict:
    if not frames:
        return {}
    out = {
        "frame_index": np.array([f.index for f in frames], dtype=np.int64),
        "frame_time_s": np.array([f.time_s for f in frames], dtype=np.float64),
        "frame_elongation": np.array([f.elongation for f in frames], dtype=np.float64),
        "frame_time_code": np.array([f.time_code for f in frames], dtype=np.float64),
        "frame_label": np.array([f.label for f in frames], dtype=str),
        "frame_node_pos_m": np.stack([f.node_pos_m for f in frames]),
        "frame_bond_intact": np.stack([f.bond_intact for f in frames]),
        "frame_bond_strain": np.stack([f.bond_strain for f in frames]),
    }
    if frames[0].soil_pos_m is not None:
        out["frame_soil_pos_m"] = np.stack([f.soil_pos_m for f in frames])
    if frames[0].body_matrix is not None:
        out["frame_body_matrix"] = np.stack([f.body_matrix for f in frames])
    return out


def _unpack_frames(extra: dict) -> list:
    if "frame_index" not in extra:
        return []
    soil, body = extra.get("frame_soil_pos_m"), extra.get("frame_body_matrix")
    return [
        Frame(int(i), float(extra["frame_time_s"][k]), float(extra["frame_elongation"][k]), extra["frame_node_pos_m"][k],
              extra["frame_bond_intact"][k], extra["frame_bond_strain"][k], label=str(extra["frame_label"][k]),
              soil_pos_m=None if soil is None else soil[k], body_matrix=None if body is None else body[k],
              time_code=float(extra["frame_time_code"][k]))
        for k, i in enumerate(extra["frame_index"])
    ]  # fmt: skip


def check_every_s(every_s) -> float:
    """``every_s`` as a float, or InputError naming the parameter and its range."""
    try:
        value = float(every_s)
    except (TypeError, ValueError):
        value = float("nan")
    if not (value >= 0.0 and np.isfinite(value)):
        raise InputError(f"checkpoint_every_s (--checkpoint-every-s) must be a finite number of seconds >= 0, got {every_s!r}")
    return value


class RunCheckpointer:
    """Writes ``resume.ckpt.npz`` into a run folder every ``every_s`` seconds of wall time (0: at every row)."""

    def __init__(self, out_dir, every_s: float = DEFAULT_EVERY_S, run_options: dict | None = None):
        every_s = check_every_s(every_s)
        self.path = Path(out_dir) / CHECKPOINT_NAME
        self.every_s = every_s
        self.run_options = dict(run_options or {})
        self.code = code_fingerprint()
        self._last = time.monotonic()

    def due(self) -> bool:
        return time.monotonic() - self._last >= self.every_s

    def save(self, state, control, progress: RunProgress, pacer, stop_rule, keeper, csv, rows: list, wall_s: float,
             resumed_at_steps=()) -> None:  # fmt: skip
        from .checkpoint import save_checkpoint
        from .jsonio import strict_json

        meta = {"kind": KIND, "code": self.code, "run": self.run_options, "progress": dataclasses.asdict(progress),
                "pacer": _pacer_state(pacer), "stop_rule": _stop_rule_state(stop_rule), "keeper_regular": keeper._regular,
                "csv_bytes": csv.bytes, "wall_s": float(wall_s), "resumed_at_steps": [int(k) for k in resumed_at_steps]}  # fmt: skip
        extra = _pack_frames(keeper.frames)
        extra["rows"] = np.asarray(rows, dtype=np.float64)
        save_checkpoint(self.path, state, control, metadata=strict_json(meta), extra=extra)
        self._last = time.monotonic()

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


@dataclasses.dataclass
class Resume:
    """What a resumed :func:`mulchwarp.protocol.run_protocol` starts from (read by :func:`read_resume`)."""

    state: object
    control: object
    progress: RunProgress
    pacer: dict
    stop_rule: dict
    keeper_regular: int
    csv_bytes: int
    rows: list
    frames: list
    wall_s: float
    resumed_at_steps: list
    run_options: dict

    def restore(self, spec, pacer, keeper) -> None:
        """Put the pacer, the stop rule, the keeper and ``spec.control``'s drive velocities back as they were."""
        for k, v in self.pacer.items():
            setattr(pacer, k, v)
        if self.stop_rule:
            spec.stop_rule.restore_state(self.stop_rule)
        keeper.frames = list(self.frames)
        keeper._regular = int(self.keeper_regular)
        ctrl = spec.control
        for name, v in self.control.clamp_velocity_m_s.items():
            ctrl.set_clamp_velocity(name, v)
        for name, v in self.control.body_velocity_m_s.items():
            ctrl.set_body_motion(name, velocity_m_s=v, angular_velocity_rad_s=self.control.body_angular_velocity_rad_s[name])


def _run_meta(meta: dict, path) -> dict:
    """``meta`` (a checkpoint's metadata), or InputError if it is not a protocol run's."""
    if meta.get("kind") != KIND:
        raise InputError(f"{path} is a checkpoint, but not of a protocol run (it has no run progress)")
    return meta


def read_meta(path) -> dict:
    """The metadata of a run checkpoint (no model needed; the arrays are not read): InputError if it is not one."""
    from .checkpoint import FORMAT
    from .jsonio import read_npz

    return _run_meta(read_npz(path, "resume checkpoint", FORMAT, "checkpoint", arrays=False)[0].get("metadata") or {}, path)


def read_resume(path, model) -> Resume:
    """A run checkpoint of ``model`` written by :class:`RunCheckpointer`."""
    from .checkpoint import load_checkpoint_extra

    state, control, meta, extra = load_checkpoint_extra(path, model)
    _run_meta(meta, path)
    rows = extra.get("rows", np.zeros((0, 0)))
    return Resume(state, control, RunProgress(**meta["progress"]), meta.get("pacer", {}), meta.get("stop_rule", {}),
                  int(meta["keeper_regular"]), int(meta["csv_bytes"]), [r for r in rows], _unpack_frames(extra),
                  float(meta.get("wall_s", 0.0)), list(meta.get("resumed_at_steps", [])), meta.get("run", {}))  # fmt: skip
