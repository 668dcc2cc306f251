"""Command-line flags of the protocol commands and scene scripts, made from the config fields' metadata.

Every flag, its unit and factor to SI and its help text are declared once, on the
config dataclass field (:func:`mulchwarp.fields.param`); values are converted to SI
here, at the edge, and nothing inside the model sees another unit.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

from .config import config_from_dict, load_config, unused_inputs
from .errors import InputError
from .fields import FACTOR, FLAG, GROUP, HELP, KIND, flag_fields


def _number(kind: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if math.isnan(v):
            raise argparse.ArgumentTypeError("must be a number, got NaN")
        if kind == "positive" and not (0.0 < v < math.inf):
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        if kind == "nonnegative" and not (0.0 <= v < math.inf):
            raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
        return v

    return parse


def _integer(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def _string(text: str) -> str:
    return text


POS, NONNEG, ANY = _number("positive"), _number("nonnegative"), _number("any")
_PARSERS = {"positive": POS, "nonnegative": NONNEG, "any": ANY, "int": _integer, "str": _string}

_METAVARS = (("-mm-min", "MM_PER_MIN"), ("-mm-s", "MM_PER_S"), ("-km-h", "KM_PER_H"), ("-mm", "MM"), ("-mpa", "MPA"), ("-n-m", "N_PER_M"), ("-j-m2", "J_PER_M2"), ("-n", "N"),
             ("-s", "SECONDS"))  # fmt: skip
_GROUPS = (("protocol", "protocol"), ("soil", "soil"), ("film", "film and bonds"), ("law", "bond-law parameters"), ("numerics", "numerics and output"))


def _parser_of(field):
    kind = field.metadata.get(KIND, "auto")
    if callable(kind):
        return kind
    if kind == "auto":
        return POS
    return _PARSERS[kind]


def _metavar(flag: str, parse) -> str:
    """What the value of ``flag`` is, in the unit the flag takes (not the SI name of the config key)."""
    for suffix, name in _METAVARS:
        if flag.endswith(suffix):
            return name
    if parse is _string:
        return "NAME"
    if parse is _integer:
        return "N"
    return "VALUE" if parse in (POS, NONNEG, ANY) else "X,Y;X,Y"


def add_film_arguments(parser: argparse.ArgumentParser, config_cls,
                       reference_help: str = "measured curve (displacement_m or displacement_mm, force_N) to overlay") -> None:
    """Add the flags of every field of ``config_cls`` that declares one, and --config/--out/--reference/--no-usd/--no-pictures/--quiet."""
    parser.add_argument("--config", metavar="FILE.toml", help="TOML config (SI keys or unit-suffixed keys); flags override it")
    parser.add_argument("--out", metavar="DIR", help="run folder (default: a new folder under runs/); must be new or empty")
    parser.add_argument("--overwrite", action="store_true", help="reuse a non-empty --out folder, removing the previous run's files first")
    parser.add_argument("--reference", metavar="CSV", help=reference_help)
    parser.add_argument("--no-usd", action="store_true", help="do not write the USD file")
    parser.add_argument("--no-pictures", action="store_true", help="draw no pictures (`mulchwarp replot` draws them later)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or progress lines")
    parser.add_argument("--animate", action="store_true", help="also write animation.gif: the kept frames (film, soil, bodies) as a GIF")
    parser.add_argument("--force", action="store_true", help="run even when the step count is above the refusal limit")
    add_checkpoint_arguments(parser)
    # The flags of the inputs a protocol does not read (mulchwarp.config.unused_inputs: a film's where it has none) are
    # still parsed, so that one given is refused with the config's reason and the flag's name rather than argparse's
    # "unrecognized arguments", but --help lists none of them.
    hidden = set(unused_inputs(config_cls))

    def help_of(name: str, text: str) -> str:
        return argparse.SUPPRESS if name in hidden else text.replace("%", "%%")

    comp = parser if "compression" in hidden else parser.add_mutually_exclusive_group()  # (argparse's usage line fails on a hidden flag in one)
    comp.add_argument("--compression", action="store_true", default=None, help=help_of("compression", "bonds also carry compression (YADE PFacet bond)"))
    comp.add_argument("--tension-only", action="store_true", default=None, help=help_of("compression", "bonds carry tension only (the paper's law)"))
    groups = {key: parser.add_argument_group(title) for key, title in _GROUPS}
    for f in flag_fields(config_cls):
        flag, text = f.metadata[FLAG], help_of(f.name, f.metadata.get(HELP, ""))
        if f.metadata.get(KIND) == "bool":  # a switch: --flag on, --no-flag off
            groups[f.metadata.get(GROUP, "film")].add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None, help=text)
            continue
        parse = _parser_of(f)
        groups[f.metadata.get(GROUP, "film")].add_argument(flag, dest=f.name, type=parse, default=None, help=text, metavar=_metavar(flag, parse))


def add_checkpoint_arguments(parser: argparse.ArgumentParser) -> None:
    """--checkpoint-every-s / --no-checkpoint: how often a run keeps the checkpoint ``mulchwarp resume`` goes on from."""
    from .resume import DEFAULT_EVERY_S

    group = parser.add_mutually_exclusive_group()
    group.add_argument("--checkpoint-every-s", type=NONNEG, default=DEFAULT_EVERY_S, metavar="SECONDS",
                       help=f"wall seconds between the run's checkpoints, from which `mulchwarp resume RUN_FOLDER` goes on after a "
                            f"kill (default {DEFAULT_EVERY_S:g}; 0: at every row; the checkpoint is removed when the run ends)")  # fmt: skip
    group.add_argument("--no-checkpoint", dest="checkpoint_every_s", action="store_const", const=None,
                       help="keep no checkpoint (a killed run cannot be resumed)")  # fmt: skip


def config_from_args(cls, args):
    """Config from --config (or defaults) with the given flags converted to SI and applied on top."""
    base = load_config(cls, args.config) if args.config else cls()
    overrides = {}
    flags = {f.name: f for f in flag_fields(cls)}
    for name, f in flags.items():
        value = getattr(args, name, None)
        if value is not None:
            factor = f.metadata.get(FACTOR)
            overrides[name] = value * factor if factor not in (None, 1.0) else value
    if getattr(args, "compression", None) and getattr(args, "tension_only", None):  # (argparse's group says so where the flags are listed)
        raise InputError("--compression and --tension-only exclude each other: give one")
    if getattr(args, "compression", None):
        overrides["compression"] = True
    if getattr(args, "tension_only", None):
        overrides["compression"] = False
    if not overrides:
        return base
    merged = {**dataclasses.asdict(base), **overrides}
    try:
        return config_from_dict(cls, merged, source="command line")
    except InputError as exc:
        msg = str(exc).removeprefix("command line: ")  # the flag says where it came from
        words = msg.split()
        first = words[0] if words else ""
        pick = [n for n in overrides if n in flags and n == first] or [n for n in overrides if n in flags and _names(msg, n)]
        if pick:
            msg = f"{msg} (flag {flags[pick[0]].metadata[FLAG]})"
        raise InputError(msg) from None


def _names(msg: str, name: str) -> bool:
    """True when ``msg`` is about field ``name`` (it starts with the name or quotes it as a word)."""
    import re

    return re.search(rf"(^|[\s'\"(]){re.escape(name)}([\s'\"=:)]|$)", msg) is not None
