"""Command-line flags shared by the protocol commands and scene scripts (units converted here, at the edge)."""

from __future__ import annotations

import argparse
import dataclasses
import math

from .config import FilmRunConfig, config_from_dict, load_config
from .errors import InputError

MM = 1e-3
MM_PER_MIN = 1e-3 / 60.0
MPA = 1e6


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


POS, NONNEG, ANY = _number("positive"), _number("nonnegative"), _number("any")


def _table(text: str):
    """'x1,y1;x2,y2;...' -> ((x1, y1), (x2, y2), ...)."""
    try:
        return tuple(tuple(float(v) for v in pair.split(",")) for pair in text.split(";") if pair.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 'x1,y1;x2,y2;...' numbers, got {text!r}") from None

# (flag, config key, parser, factor to SI, help)
FILM_FLAGS = (
    ("--spacing-mm", "spacing_m", POS, MM, "node spacing u [mm] (default 1)"),
    ("--topology", "topology", str, None, "lattice: symmetric (default) or asymmetric"),
    ("--thickness-mm", "thickness_m", POS, MM, "film thickness D [mm] (default 0.01)"),
    ("--density", "density_kg_m3", POS, 1.0, "film density [kg/m^3] (default 920)"),
    ("--youngs-mpa", "youngs_modulus_Pa", POS, MPA, "Young's modulus E [MPa] (default 6.82)"),
    ("--stiffness", "stiffness_calibration", str, None, "bond stiffness calibration: paper (Eq. 18, default) or lattice (exact)"),
    ("--stiffness-n-m", "bond_stiffness_N_m", POS, 1.0, "bond stiffness k_n [N/m] (overrides --stiffness)"),
    ("--strength-mpa", "tensile_strength_Pa", POS, MPA, "bond tensile strength sigma [MPa]; F_max = sigma D u"),
    ("--break-force-n", "bond_break_force_N", POS, 1.0, "bond breaking force F_max [N] (overrides --strength-mpa)"),
    ("--bond-law", "bond_law", str, None, "elastic (paper, default), elastoplastic or viscoelastic"),
    ("--yield-strain", "yield_strain", POS, 1.0, "elastoplastic: bond stretch/spacing at yield (default 0.1)"),
    ("--hardening-ratio", "hardening_ratio", NONNEG, 1.0, "elastoplastic: hardening slope / k (default 0.05)"),
    ("--hardening-table", "hardening_table", _table, None, "elastoplastic: multilinear backbone 'x1,y1;x2,y2' (x = stretch/yield stretch, y = force/yield force)"),
    ("--break-strain", "break_strain", POS, 1.0, "bond strain at failure (elastic, elastoplastic; default none: strength only)"),
    ("--damping-time-s", "damping_time_s", NONNEG, 1.0, "viscoelastic: dashpot c = this x k [s]"),
    ("--maxwell-ratio", "maxwell_ratio", NONNEG, 1.0, "viscoelastic: Maxwell-arm stiffness / k"),
    ("--maxwell-time-s", "maxwell_time_s", NONNEG, 1.0, "viscoelastic: Maxwell relaxation time [s]"),
    ("--td-stiffness-ratio", "td_stiffness_ratio", POS, 1.0, "anisotropy: E_TD / E_MD (default 1)"),
    ("--td-strength-ratio", "td_strength_ratio", POS, 1.0, "anisotropy: TD / MD bond strength (default 1)"),
    ("--weibull-modulus", "weibull_modulus", NONNEG, 1.0, "random bond strength: Weibull modulus (0: off, default)"),
    ("--speedup", "speedup", POS, 1.0, "loading speed-up factor over the standard speed (default 50)"),
    ("--mass-scale", "mass_scale", POS, 1.0, "node mass scaling factor (default 1)"),
    ("--damping", "damping", NONNEG, 1.0, "Cundall local damping in [0, 1) (default 0.2)"),
    ("--dt-s", "dt_s", POS, 1.0, "time step [s] (default: dt-safety x stable limit)"),
    ("--frames", "frames", _integer, None, "output rows in curve.csv up to the maximum elongation (default 1000)"),
    ("--usd-every", "usd_every", _integer, None, "write every n-th output frame to USD (default 5)"),
    ("--device", "device", str, None, "Warp device: cpu (default) or cuda:0"),
    ("--seed", "seed", _integer, None, "random seed (strength scatter)"),
)


_METAVARS = (("-mm-min", "MM_PER_MIN"), ("-mm", "MM"), ("-mpa", "MPA"), ("-n-m", "N_PER_M"), ("-n", "N"), ("-s", "SECONDS"))


def _metavar(flag: str, typ) -> str:
    """What the value of ``flag`` is, in the unit the flag takes (not the SI name of the config key)."""
    for suffix, name in _METAVARS:
        if flag.endswith(suffix):
            return name
    if typ is _table:
        return "X,Y;X,Y"
    return "NAME" if typ is str else "N" if typ is _integer else "VALUE"


def add_film_arguments(parser: argparse.ArgumentParser, protocol_flags=()) -> None:
    """Add the protocol's flags, the shared film flags, and --config/--out/--reference/--no-usd/--quiet."""
    parser.add_argument("--config", metavar="FILE.toml", help="TOML config (SI keys or unit-suffixed keys); flags override it")
    parser.add_argument("--out", metavar="DIR", help="run folder (default: a new folder under runs/)")
    parser.add_argument("--reference", metavar="CSV", help="measured curve (displacement_m or displacement_mm, force_N) to overlay")
    parser.add_argument("--no-usd", action="store_true", help="do not write the USD file")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    comp = parser.add_mutually_exclusive_group()
    comp.add_argument("--compression", action="store_true", default=None, help="bonds also carry compression (YADE PFacet bond)")
    comp.add_argument("--tension-only", action="store_true", default=None, help="bonds carry tension only (the paper's law)")
    group = parser.add_argument_group("protocol")
    for flag, key, typ, factor, help_ in protocol_flags:
        group.add_argument(flag, dest=key, type=typ, default=None, help=help_, metavar=_metavar(flag, typ))
    group = parser.add_argument_group("film, bond law and numerics")
    for flag, key, typ, factor, help_ in FILM_FLAGS:
        group.add_argument(flag, dest=key, type=typ, default=None, help=help_, metavar=_metavar(flag, typ))


def config_from_args(cls: type[FilmRunConfig], args, protocol_flags=()) -> FilmRunConfig:
    """Config from --config (or defaults) with the given flags converted to SI and applied on top."""
    base = load_config(cls, args.config) if args.config else cls()
    overrides = {}
    for flag, key, typ, factor, help_ in (*protocol_flags, *FILM_FLAGS):
        value = getattr(args, key, None)
        if value is not None:
            overrides[key] = value * factor if factor not in (None, 1.0) else value
    if args.compression:
        overrides["compression"] = True
    if getattr(args, "tension_only", None):
        overrides["compression"] = False
    if not overrides:
        return base
    merged = {**dataclasses.asdict(base), **overrides}
    try:
        return config_from_dict(cls, merged, source="command line")
    except InputError as exc:
        flag_of = {key: flag for flag, key, *_ in (*protocol_flags, *FILM_FLAGS)}
        msg = str(exc)
        for key, flag in flag_of.items():
            if key in overrides and key in msg:
                msg = f"{msg} (flag {flag})"
                break
        raise InputError(msg) from None
