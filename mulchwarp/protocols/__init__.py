"""Protocols as plugins: one module per virtual test, each exporting one :class:`Protocol`.

A protocol module defines its config class (a :class:`mulchwarp.config.FilmRunConfig`
subclass whose geometry fields carry their own flags), ``build`` (config -> a
:class:`mulchwarp.protocol.ProtocolSetup`, with the CSV columns and stop rule in its
spec), ``summarize``, ``write_pictures`` and ``format_summary``, and registers
``PROTOCOL = Protocol(...)`` with :func:`register`. The CLI, ``replot``, ``inspect`` and
the scene scripts iterate over :data:`PROTOCOLS`; a new protocol is one module here,
one scene script and its tests.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import logging
import pkgutil
from collections.abc import Callable
from pathlib import Path

from ..errors import InputError
from ..resume import DEFAULT_EVERY_S as DEFAULT_CHECKPOINT_EVERY_S

log = logging.getLogger(__name__)

PROTOCOLS: dict = {}


@dataclasses.dataclass(frozen=True)
class Protocol:
    """One virtual test.

    Attributes:
        name: the subcommand (``mulchwarp NAME``) and run-folder prefix.
        title: the standard and paper section it reproduces (in summaries).
        help: one line for ``mulchwarp --help``.
        config_cls: its frozen config dataclass.
        build: config -> ProtocolSetup (model, solver, control, spec; nothing runs). A soil scene's build also takes
            ``log`` (its preparation's lines), ``base_bed`` (a run folder's poured bed) and ``prepare`` (False: the
            model alone, its burial or fill not settled), and sets ``setup.base_bed`` for the run folder to keep
            (:meth:`build_logged`, :func:`replot`).
        summarize: (setup, result, resolved, reference, out) -> summary dict.
        write_pictures: (setup, result, summary, out) -> None.
        format_summary: summary -> a few lines for the terminal.
        headline: summary.json's headline numbers: what ``mulchwarp inspect`` shows of a run folder, and a sweep's
            ``responses`` when its spec names none.
        animation_view: the view of ``--animate``'s GIF: "top" (x-y), "side" (x-z) or "front" (y-z).
        read_reference: path -> the measured reference ``--reference`` gives (checked before the run; ``summarize``
            and ``write_pictures`` compare with it); None: a force-displacement curve
            (:func:`mulchwarp.reference.read_reference`).
        reference_help: what ``--reference`` takes, for ``--help``.
        reference_residuals: the run's comparison with its reference (summary.json's "reference") -> {name: relative
            residual}, what ``mulchwarp fit`` minimizes with a reference; None: a force curve's
            (:func:`mulchwarp.reference.curve_residuals`).
    """

    name: str
    title: str
    help: str
    config_cls: type
    build: Callable
    summarize: Callable
    write_pictures: Callable
    format_summary: Callable
    headline: tuple[str, ...] = ()
    animation_view: str = "top"
    read_reference: Callable | None = None
    reference_help: str = "measured curve (displacement_m or displacement_mm, force_N) to overlay"
    reference_residuals: Callable | None = None

    def residuals_from_reference(self, comparison: dict | None) -> dict:
        """{name: relative residual} of a run's comparison with its reference (an empty or missing one: 1 each)."""
        from ..reference import curve_residuals

        return (self.reference_residuals or curve_residuals)(comparison or {})

    def load_reference(self, path):
        """The measured reference in ``path``, read by this protocol's reader (an InputError if it is not one)."""
        from ..reference import read_reference

        return (self.read_reference or read_reference)(path)

    def run(self, config=None, out_dir=None, reference=None, write_usd: bool = True, progress=None, overwrite: bool = False,
            force: bool = False, animate: bool = False, checkpoint_every_s: float | None = DEFAULT_CHECKPOINT_EVERY_S,
            pictures: bool = True, build_log=print) -> dict:  # fmt: skip
        """Build and run this protocol into a run folder; returns the summary dict (``animate``: also animation.gif;
        ``pictures=False``: no pictures, as for a sweep's or a fit's trials; :func:`replot` draws them later).

        ``checkpoint_every_s``: wall seconds between the run's checkpoints, from which :func:`resume` goes on after a
        kill (0: at every row; None: none). ``build_log``: where the build's lines go (a soil scene's preparation:
        :class:`mulchwarp.soilbed.PrepProgress`), for a protocol whose build takes one.
        """
        from ..protocol import run_and_report
        from ..resume import check_every_s
        from ..runfolder import check_run_dir

        if checkpoint_every_s is not None:
            check_every_s(checkpoint_every_s)  # before the (maybe long) build
        if reference is not None:
            self.load_reference(reference)  # likewise (a soil scene's preparation takes minutes); run_and_report reads it again
        check_run_dir(out_dir, overwrite)  # a full --out folder too (run_and_report takes the folder, locked, after the build)
        setup = self.build_logged(config or self.config_cls(), build_log)
        return run_and_report(self, setup, out_dir=out_dir, reference=reference, write_usd=write_usd, progress=progress,
                              overwrite=overwrite, force=force, animate=animate, checkpoint_every_s=checkpoint_every_s,
                              pictures=pictures)  # fmt: skip

    def build_logged(self, config, build_log=print, **options):
        """``build(config)``, its lines through ``build_log`` where the build takes a ``log`` (the soil protocols'
        preparation), and those of ``options`` its build takes (the soil protocols' ``base_bed`` and ``prepare``)."""
        import inspect

        params = inspect.signature(self.build).parameters
        kw = {k: v for k, v in options.items() if k in params}
        if "log" in params:
            kw["log"] = build_log
        return self.build(config, **kw)


def register(protocol: Protocol) -> Protocol:
    """Add ``protocol`` to :data:`PROTOCOLS` under its name."""
    if protocol.name in PROTOCOLS:
        raise ValueError(f"protocol {protocol.name!r} registered twice")
    PROTOCOLS[protocol.name] = protocol
    return protocol


def get(name: str) -> Protocol:
    """The protocol called ``name``, or InputError listing the known ones."""
    if name not in PROTOCOLS:
        raise InputError(f"unknown protocol {name!r}; known: {list(PROTOCOLS)}")
    return PROTOCOLS[name]


def headlines() -> dict:
    """{name: :attr:`Protocol.headline`} of every protocol (what :func:`mulchwarp.runfolder.describe_folder` shows)."""
    return {name: p.headline for name, p in PROTOCOLS.items()}


def protocol_of_run(resolved: dict) -> Protocol:
    """The protocol that wrote a run folder, from its config.resolved.json."""
    name = resolved.get("protocol_name")
    if name is None:  # round-1 run folders: the title only
        title = str(resolved.get("protocol", ""))
        name = next((n for n in PROTOCOLS if title.startswith(n)), None)
    if name is None:
        raise InputError(f"config.resolved.json names no known protocol (got {resolved.get('protocol')!r}); known: {list(PROTOCOLS)}")
    return get(name)


def replot(run_dir, animate: bool = False) -> Path:
    """Redraw a run folder's pictures from its files; rebuild summary.json from curve.csv when it is missing.

    ``animate``: also (re)write animation.gif from the USD's frames.

    Needs config.resolved.json and curve.csv; summary.json and the USD file are optional
    (a killed or ``--no-usd`` run): without a USD the pictures that need frames are skipped.
    """
    from ..protocol import common_summary, load_result, with_contact_check
    from ..jsonio import write_json_atomic

    run_dir = Path(run_dir)
    resolved = _read_resolved(run_dir)
    protocol = protocol_of_run(resolved)
    summary_path = run_dir / "summary.json"
    summary = None
    if summary_path.exists():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            summary = None
    # the pictures need the model only: a soil scene's is built from the folder's own poured bed, and its burial is not
    # settled again (minutes after a new version of the code); a summary to rebuild needs the scene as it was run
    summarized = summary is not None and str(summary.get("postprocessing", "")).startswith("done")  # the run's, or a replot's
    setup = _build_run(protocol, run_dir, resolved, prepare=not summarized)
    result = load_result(run_dir, summary)
    ref_file = (summary or {}).get("reference", {}).get("file")
    ref = protocol.load_reference(ref_file) if ref_file and Path(ref_file).exists() else None
    if not summarized:
        # warn=False: the protocol's own summarize says the warnings that apply to it (a repose or a pickup has no
        # clamp forces to compare at small strain)
        base = summary or common_summary(result, setup.model, float(result.column("force_N").max()) if result.rows.size else 0.0,
                                         resolved, run_dir, warn=False)  # fmt: skip
        summary = with_contact_check({**base, **protocol.summarize(setup, result, resolved, ref, run_dir), "postprocessing": "done (replot)"},
                                     setup.model)  # fmt: skip
        if "steps" in base:
            summary["steps"] = base["steps"]
        write_json_atomic(summary_path, summary)
    protocol.write_pictures(setup, result, summary, run_dir, ref)
    if summary.pop("pictures", None) is not None:  # a run made without pictures (a sweep's or a fit's trial) has them now
        write_json_atomic(summary_path, summary)
    if animate:
        from ..animation import animate_run

        if animate_run(protocol, setup, result, run_dir) is None:
            raise InputError(f"{run_dir} has no frames to animate (a --no-usd run keeps none on disk)")
    return run_dir


def _read_resolved(run_dir: Path) -> dict:
    resolved_path = run_dir / "config.resolved.json"
    if not run_dir.exists():
        raise InputError(f"{run_dir} does not exist")
    if not resolved_path.exists():
        raise InputError(f"{run_dir} is not a run folder (no config.resolved.json)")
    try:
        return json.loads(resolved_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{resolved_path}: not readable JSON ({exc})") from None


def _build_run(protocol: Protocol, run_dir: Path, resolved: dict, build_log=print, prepare: bool = True):
    """The setup of the run in ``run_dir``, built again from its config.resolved.json (``resolved``) and, for a soil
    scene, the poured bed the folder keeps (:data:`mulchwarp.runfolder.SOIL_BASE_NAME`; a folder from before it was
    kept: the cache's, or poured again). ``prepare=False``: the model alone, the scene's burial or fill not settled
    (its pictures)."""
    from ..config import config_from_dict
    from ..runfolder import SOIL_BASE_NAME

    config = config_from_dict(protocol.config_cls, resolved["config"], source=str(run_dir / "config.resolved.json"))
    base = run_dir / SOIL_BASE_NAME
    return protocol.build_logged(config, build_log, base_bed=base if base.is_file() else None, prepare=prepare)


def resume(run_dir, progress=None, checkpoint_every_s: float | None = DEFAULT_CHECKPOINT_EVERY_S, force: bool = False,
           build_log=print) -> dict:
    """Go on with a killed or interrupted run from its last checkpoint (:mod:`mulchwarp.resume`); returns its summary.

    The setup is built again from config.resolved.json; the run then ends as the run that never stopped
    would have (curve.csv, the USD and summary.json the same on CPU, the wall times aside). Refused, before
    any stepping, when the folder has no checkpoint, when another run holds the folder, when mulchwarp's code,
    the packages it depends on or the CPU changed since the checkpoint, or when the rebuilt inputs differ from
    the run's (``force``: go on anyway in the last two cases, not bit for bit). A reference curve that is gone
    is left out of the summary, with a warning. ``build_log``: where the build's lines go (:meth:`Protocol.run`'s ``log``).
    """
    from ..jsonio import strict_json
    from ..protocol import finish_run, resolved_inputs
    from ..resume import CHECKPOINT_NAME, RunCheckpointer, check_every_s, code_fingerprint, read_meta, read_resume
    from ..runfolder import lock, unlock

    run_dir = Path(run_dir)
    if checkpoint_every_s is not None:
        check_every_s(checkpoint_every_s)
    resolved = _read_resolved(run_dir)
    path = run_dir / CHECKPOINT_NAME
    if not path.exists():
        raise InputError(f"{run_dir} has no checkpoint ({CHECKPOINT_NAME}) to resume from: the run ended (its checkpoint is "
                         "removed then), ran without checkpoints, or was stopped before its first one")  # fmt: skip
    meta = read_meta(path)
    if meta.get("code") != code_fingerprint() and not force:
        raise InputError(f"mulchwarp's code (or numpy, scipy, trimesh, warp, or the CPU) changed since {path} was written; the run would "
                         "not go on as the run that never stopped (rerun it, or pass --force to resume anyway)")  # fmt: skip
    protocol = protocol_of_run(resolved)
    options = meta.get("run", {})
    lock(run_dir)  # before the (maybe long) build: a run still alive in this folder is refused at once
    try:
        ref_file = options.get("reference")
        ref = protocol.load_reference(ref_file) if ref_file and Path(ref_file).exists() else None
        if ref_file and ref is None:
            log.warning("the run's reference %s is gone; the resumed run's summary does not compare with it", ref_file)
        setup = _build_run(protocol, run_dir, resolved, build_log)
        rebuilt = strict_json(resolved_inputs(protocol, setup))
        if rebuilt != resolved and not force:
            diff = sorted(k for k in set(rebuilt) | set(resolved) if rebuilt.get(k) != resolved.get(k))
            raise InputError(f"{run_dir}: the setup built again differs from the run's ({', '.join(diff)}); it cannot go on alike "
                             "(pass --force to resume anyway)")  # fmt: skip
        saved = read_resume(path, setup.model)
        at = saved.state.step_count
        if progress is not False:
            import sys

            print(f"{setup.spec.name}: resuming {run_dir} at step {at:,} ({saved.state.time_s:.4g} s simulated)", file=sys.stderr,
                  flush=True)  # fmt: skip
        checkpointer = None
        if checkpoint_every_s is not None:
            checkpointer = RunCheckpointer(run_dir, checkpoint_every_s, options)
        return finish_run(protocol, setup, run_dir, resolved, ref, bool(options.get("write_usd", True)), progress,
                          bool(options.get("animate", False)), checkpointer, resume=saved,
                          pictures=bool(options.get("pictures", True)))  # fmt: skip
    finally:
        unlock(run_dir)


def _discover() -> None:
    order = {"tensile": 0, "tear": 1}
    for module in sorted(pkgutil.iter_modules(__path__), key=lambda m: (order.get(m.name, 9), m.name)):
        importlib.import_module(f"{__name__}.{module.name}")


_discover()
