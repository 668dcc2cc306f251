"""Run configuration: frozen dataclasses read from TOML (SI keys, or keys with explicit units).

Keys are the dataclass field names, which carry their SI unit (``width_m``,
``pull_speed_m_s``, ``youngs_modulus_Pa``). A key may instead carry another
unit, converted here at the edge: ``_mm`` -> ``_m``, ``_um`` -> ``_m``,
``_mm_min`` -> ``_m_s``, ``_MPa`` -> ``_Pa``. Unknown keys are rejected with
the list of allowed ones.

The fields shared by every protocol (material, bond law, numerics) live in
:class:`FilmRunConfig`; protocols subclass it with their geometry.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path

from .bondlaw import (
    BOND_LAWS,
    Anisotropy,
    ElasticBond,
    ElastoplasticBond,
    StrengthScatter,
    ViscoelasticBond,
    anisotropic_symmetric_stiffness,
    validate_hardening_table,
)
from .errors import InputError, require_finite_positive, require_range
from .film import TOPOLOGIES
from .material import (
    PAPER_SPACING_M,
    PAPER_THICKNESS_M,
    PAPER_YOUNGS_MODULUS_PA,
    PE_DENSITY_KG_M3,
    FilmMaterial,
    break_force_from_strength,
    lattice_bond_stiffness,
    paper_bond_stiffness,
)

# (suffix in a key, SI suffix of the field, factor to SI)
UNIT_SUFFIXES = (
    ("_mm_min", "_m_s", 1e-3 / 60.0),
    ("_mm", "_m", 1e-3),
    ("_um", "_m", 1e-6),
    ("_MPa", "_Pa", 1e6),
)

STIFFNESS_CALIBRATIONS = ("paper", "lattice")

# Default bond strength: chosen so the default (paper) tensile strip separates near the
# paper's 200 % elongation; see docs/tensile.md for the sweep that fixed it.
DEFAULT_TENSILE_STRENGTH_PA = 9.9e6


@dataclasses.dataclass(frozen=True)
class FilmRunConfig:
    """Material, bond law and numerics shared by the protocols (SI units).

    Bond law: ``bond_law`` is "elastic" (the paper), "elastoplastic" or
    "viscoelastic". Stiffness: ``stiffness_calibration`` "paper" (Eq. 18) or
    "lattice" (exact for the built lattice, see mulchwarp.material), unless
    ``bond_stiffness_N_m`` is given. Breaking force: ``bond_break_force_N`` or
    tensile_strength_Pa x thickness x spacing.
    """

    spacing_m: float = PAPER_SPACING_M
    topology: str = "symmetric"
    thickness_m: float = PAPER_THICKNESS_M
    density_kg_m3: float = PE_DENSITY_KG_M3
    youngs_modulus_Pa: float = PAPER_YOUNGS_MODULUS_PA
    stiffness_calibration: str = "paper"
    bond_stiffness_N_m: float | None = None
    tensile_strength_Pa: float = DEFAULT_TENSILE_STRENGTH_PA
    bond_break_force_N: float | None = None
    compression: bool = False
    bond_law: str = "elastic"
    # failure strain of a bond (elastic and elastoplastic laws; inf: strength only)
    break_strain: float = math.inf
    # elastoplastic law: yield at yield_strain of bond stretch, hardening slope ratio H/k
    yield_strain: float = 0.1
    hardening_ratio: float = 0.05
    # optional multilinear backbone: [[stretch / yield stretch, force / yield force], ...] after (1, 1)
    hardening_table: tuple | None = None
    # viscoelastic law: dashpot c = damping_time_s x k; Maxwell arm k_M = maxwell_ratio x k
    damping_time_s: float = 0.0
    maxwell_ratio: float = 0.0
    maxwell_time_s: float = 0.0
    # anisotropy (TD relative to MD) and strength scatter
    td_stiffness_ratio: float = 1.0
    td_strength_ratio: float = 1.0
    weibull_modulus: float = 0.0  # 0: no scatter
    # numerics
    speedup: float = 50.0
    mass_scale: float = 1.0
    damping: float = 0.2
    dt_s: float | None = None
    dt_safety: float = 0.9
    frames: int = 1000
    usd_every: int = 5
    device: str = "cpu"
    seed: int = 0

    def __post_init__(self):
        require_finite_positive("spacing_m", self.spacing_m, "m")
        if self.topology not in TOPOLOGIES:
            raise InputError(f"topology must be one of {list(TOPOLOGIES)}, got {self.topology!r}")
        FilmMaterial(self.thickness_m, self.density_kg_m3, self.youngs_modulus_Pa)
        if self.stiffness_calibration not in STIFFNESS_CALIBRATIONS:
            raise InputError(f"stiffness_calibration must be one of {list(STIFFNESS_CALIBRATIONS)}, got {self.stiffness_calibration!r}")
        if self.bond_stiffness_N_m is not None:
            require_finite_positive("bond_stiffness_N_m", self.bond_stiffness_N_m, "N/m")
        require_finite_positive("tensile_strength_Pa", self.tensile_strength_Pa, "Pa")
        if self.bond_break_force_N is not None:
            require_finite_positive("bond_break_force_N", self.bond_break_force_N, "N")
        if self.bond_law not in BOND_LAWS:
            raise InputError(f"bond_law must be one of {list(BOND_LAWS)}, got {self.bond_law!r}")
        require_finite_positive("yield_strain", self.yield_strain)
        require_range("hardening_ratio", self.hardening_ratio, 0.0, 1.0, hi_open=True)
        if self.hardening_table is not None:
            object.__setattr__(self, "hardening_table", validate_hardening_table(self.hardening_table))
        if not float(self.break_strain) > 0.0:
            raise InputError(f"break_strain must be > 0 (inf: none), got {self.break_strain!r}")
        require_range("damping_time_s", self.damping_time_s, 0.0, math.inf, "s", hi_open=True)
        require_range("maxwell_ratio", self.maxwell_ratio, 0.0, math.inf, hi_open=True)
        require_range("maxwell_time_s", self.maxwell_time_s, 0.0, math.inf, "s", hi_open=True)
        require_finite_positive("td_stiffness_ratio", self.td_stiffness_ratio)
        require_finite_positive("td_strength_ratio", self.td_strength_ratio)
        if self.weibull_modulus != 0.0:
            require_range("weibull_modulus", self.weibull_modulus, 0.5, 1000.0)
        require_finite_positive("speedup", self.speedup)
        require_finite_positive("mass_scale", self.mass_scale)
        require_range("damping", self.damping, 0.0, 1.0, hi_open=True)
        if self.dt_s is not None:
            require_finite_positive("dt_s", self.dt_s, "s")
        require_range("dt_safety", self.dt_safety, 0.0, 1.0, lo_open=True)
        for name in ("frames", "usd_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise InputError(f"{name} must be an integer >= 1, got {v!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise InputError(f"seed must be an integer >= 0, got {self.seed!r}")

    # -- derived objects --------------------------------------------------------------------

    def material(self) -> FilmMaterial:
        return FilmMaterial(self.thickness_m, self.density_kg_m3, self.youngs_modulus_Pa)

    def stiffness_N_m(self, width_m: float) -> float:
        """Bond stiffness k [N/m] for a strip of this width, by the chosen calibration."""
        if self.bond_stiffness_N_m is not None:
            return float(self.bond_stiffness_N_m)
        if self.stiffness_calibration == "paper":
            return paper_bond_stiffness(self.youngs_modulus_Pa, self.thickness_m, self.spacing_m, width_m)
        return lattice_bond_stiffness(self.youngs_modulus_Pa, self.thickness_m, self.spacing_m, width_m, self.topology, self.compression)

    def break_force_N(self) -> float:
        if self.bond_break_force_N is not None:
            return float(self.bond_break_force_N)
        return break_force_from_strength(self.tensile_strength_Pa, self.thickness_m, self.spacing_m)

    def make_bond_law(self, width_m: float):
        k = self.stiffness_N_m(width_m)
        fmax = self.break_force_N()
        if self.bond_law == "elastic":
            return ElasticBond(k, fmax, self.compression, break_strain=self.break_strain)
        if self.bond_law == "elastoplastic":
            return ElastoplasticBond(
                stiffness_N_m=k,
                yield_force_N=k * self.yield_strain * self.spacing_m,
                hardening_stiffness_N_m=self.hardening_ratio * k,
                break_force_N=fmax,
                break_strain=self.break_strain,
                compression=self.compression,
                hardening_table=None if self.hardening_table is None else tuple(tuple(p) for p in self.hardening_table),
            )
        return ViscoelasticBond(
            stiffness_N_m=k,
            damping_N_s_m=self.damping_time_s * k,
            break_force_N=fmax,
            maxwell_stiffness_N_m=self.maxwell_ratio * k,
            maxwell_time_s=self.maxwell_time_s,
            compression=self.compression,
        )

    def anisotropy(self) -> Anisotropy | None:
        if self.td_stiffness_ratio == 1.0 and self.td_strength_ratio == 1.0:
            return None
        if self.topology != "symmetric":
            raise InputError("td_stiffness_ratio / td_strength_ratio need topology = 'symmetric' (calibrated there)")
        # Keep E_MD as calibrated; E_TD = ratio x E_MD. Diagonals keep the isotropic value k.
        c11 = 1.5  # isotropic symmetric lattice, in units of k: E_2D = C11 - C12^2/C11 = 4/3
        e_md = c11 - 0.25 / c11
        kx, ky = anisotropic_symmetric_stiffness(e_md, self.td_stiffness_ratio * e_md, 1.0)
        return Anisotropy(kx, ky, 1.0, self.td_strength_ratio, diagonal_stiffness_factor=1.0)

    def strength_scatter(self) -> StrengthScatter | None:
        if self.weibull_modulus == 0.0:
            return None
        return StrengthScatter(self.weibull_modulus, self.seed)

    def model_builder(self, film, width_m: float):
        """A ModelBuilder for ``film`` with this config's material, bond law (calibrated for width_m) and modifiers."""
        from .model import ModelBuilder

        builder = ModelBuilder(film, self.material(), self.make_bond_law(width_m), mass_scale=self.mass_scale)
        builder.anisotropy = self.anisotropy()
        builder.strength_scatter = self.strength_scatter()
        return builder

    def solver_and_dt(self, model):
        """The Solver for ``model`` (this config's damping) and the checked time step [s]."""
        from .solver import Solver

        solver = Solver(model, damping=self.damping)
        dt = self.dt_s if self.dt_s is not None else self.dt_safety * solver.stable_dt_s
        model.check_time_step(dt)
        return solver, dt


T = typing.TypeVar("T")


def config_from_dict(cls: type[T], data: dict, source: str = "config") -> T:
    """Build ``cls`` from a dict, converting unit-suffixed keys and rejecting unknown ones."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in data.items():
        name, factor = _resolve_key(key, fields)
        if name is None:
            allowed = ", ".join(sorted(fields))
            raise InputError(f"{source}: unknown key {key!r}; allowed keys (SI, or with _mm/_um/_mm_min/_MPa): {allowed}")
        if name in values:
            raise InputError(f"{source}: {name!r} given twice (as {key!r})")
        if factor != 1.0:
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise InputError(f"{source}: {key} must be a number, got {value!r}")
            value = float(value) * factor
        values[name] = _coerce(fields[name], value, key, source)
    return cls(**values)


def load_config(cls: type[T], path) -> T:
    """Read a TOML file into ``cls`` (a protocol config dataclass)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"config file {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"config file {path}: invalid TOML ({exc})") from None
    return config_from_dict(cls, data, source=str(path))


def _resolve_key(key: str, fields: dict):
    if key in fields:
        return key, 1.0
    for suffix, si, factor in UNIT_SUFFIXES:
        if key.endswith(suffix):
            base = key[: -len(suffix)] + si
            if base in fields:
                return base, factor
    return None, 1.0


def _coerce(field, value, key: str, source: str):
    hint = str(field.type)
    if value is None:
        return None
    if "bool" in hint:
        if not isinstance(value, bool):
            raise InputError(f"{source}: {key} must be true or false, got {value!r}")
        return value
    if "int" in hint and "float" not in hint:
        if not isinstance(value, int) or isinstance(value, bool):
            raise InputError(f"{source}: {key} must be an integer, got {value!r}")
        return value
    if "float" in hint:
        if isinstance(value, str) and value.strip().lower() in ("inf", "infinity"):
            return math.inf
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise InputError(f"{source}: {key} must be a number, got {value!r}")
        return float(value)
    if "str" in hint and not isinstance(value, str):
        raise InputError(f"{source}: {key} must be a string, got {value!r}")
    return value
