"""The ``mulchwarp`` command: ``tensile``, ``tear``, ``inspect``.

Inputs on the command line are in mm, mm/min and MPa; they are converted to SI
here and nothing inside the model sees another unit.
"""

from __future__ import annotations

import argparse
import logging
import sys

from .errors import InputError

log = logging.getLogger("mulchwarp")


def build_parser() -> argparse.ArgumentParser:
    from .cliargs import add_film_arguments
    from .tear import TEAR_FLAGS
    from .tensile import TENSILE_FLAGS

    parser = argparse.ArgumentParser(prog="mulchwarp", description="Virtual mulch film tests on NVIDIA Warp (SI inside; mm at the CLI)")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("tensile", help="the paper's virtual tensile test (GB/T 13022)", description="Virtual tensile test (GB/T 13022-1991)")
    add_film_arguments(p, TENSILE_FLAGS)
    p = sub.add_parser("tear", help="the paper's virtual trouser tear test (GB/T 16578)", description="Virtual trouser tear test (GB/T 16578-2008)")
    add_film_arguments(p, TEAR_FLAGS)
    p = sub.add_parser("inspect", help="summarize a run's USD file (or run folder)")
    p.add_argument("path", help="RUN.usd[c|a] or a run folder")
    p = sub.add_parser("replot", help="redraw the pictures of a run folder from its files")
    p.add_argument("path", help="a run folder of mulchwarp tensile or tear")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "inspect":
        return _guarded(args.command, lambda: print(_describe(args.path)) or 0)
    if args.command == "replot":
        return _guarded(args.command, lambda: _replot(args.path))
    return protocol_main(args.command, args)


def protocol_main(command: str, args) -> int:
    """Run protocol ``command`` ("tensile" or "tear") from parsed args; errors become messages and exit codes."""
    return _guarded(command, lambda: run_protocol_command(command, args), verbose=getattr(args, "verbose", False))


def _replot(path) -> int:
    import json
    from pathlib import Path

    from . import tear, tensile
    from .protocol import replot

    resolved = Path(path) / "config.resolved.json"
    if not resolved.exists():
        raise InputError(f"{path} is not a run folder (no config.resolved.json)")
    protocol = tensile if json.loads(resolved.read_text())["protocol"].startswith("tensile") else tear
    config_cls = protocol.TensileConfig if protocol is tensile else protocol.TearConfig
    replot(path, protocol.build, config_cls, protocol.write_pictures)
    print(f"pictures redrawn in {path}")
    return 0


def _describe(path) -> str:
    from .usd import describe_run

    return describe_run(path)


def _guarded(command: str, fn, verbose: bool = False) -> int:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(levelname)s: %(message)s")
    import warp as wp

    wp.config.log_level = wp.LOG_DEBUG if verbose else wp.LOG_ERROR  # no module-load chatter, no CUDA-missing warning on CPU
    try:
        return fn()
    except InputError as exc:
        print(f"mulchwarp {command}: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, OSError) as exc:
        print(f"mulchwarp {command}: error: {exc}", file=sys.stderr)
        return 2


def run_protocol_command(command: str, args) -> int:
    """Config from args, run, print the summary; returns the exit code (3: diverged, 130: interrupted)."""
    from .cliargs import config_from_args

    if command == "tensile":
        from . import tensile as protocol

        cfg = config_from_args(protocol.TensileConfig, args, protocol.TENSILE_FLAGS)
    else:
        from . import tear as protocol

        cfg = config_from_args(protocol.TearConfig, args, protocol.TEAR_FLAGS)
    progress = False if args.quiet else None
    summary = protocol.run(cfg, out_dir=args.out, reference=args.reference, write_usd=not args.no_usd, progress=progress)
    print(protocol.format_summary(summary))
    print(f"run folder: {summary['run_folder']}")
    if summary["status"] == "diverged":
        return 3
    if summary["status"] == "interrupted":
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
