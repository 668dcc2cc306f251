"""Bond laws (per-bond force-stretch relations) and per-bond parameter modifiers.

A law holds scalar parameters in SI; the model expands them to per-bond arrays,
which modifiers (anisotropy, random strength) may then scale. Each law has its
own kernel in ``mulchwarp.kernels.bonds``; the paper's :class:`ElasticBond` is
the default and its kernel is untouched by the others.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np

from .errors import InputError, require_finite_positive, require_range


def _check_common(law) -> None:
    require_finite_positive("stiffness_N_m", law.stiffness_N_m, "N/m")
    bf = float(law.break_force_N)
    if not (bf > 0.0):
        raise InputError(f"break_force_N must be > 0 [N] (inf: unbreakable), got {law.break_force_N!r}")


@dataclasses.dataclass(frozen=True)
class ElasticBond:
    """The paper's law: F = k (d - d_eq), tension only unless ``compression``; breaks at F > F_max.

    Attributes:
        stiffness_N_m: k_n [N/m].
        break_force_N: F_max = sigma A [N] (inf: never breaks).
        compression: bonds also push when shorter than rest (YADE's standard PFacet bond).
        break_strain: alternatively (or as well) a failure strain: each bond's F_max is
            min(break_force_N, k L0 break_strain), so shorter bonds break at a lower force.
    """

    stiffness_N_m: float
    break_force_N: float = math.inf
    compression: bool = False
    break_strain: float = math.inf
    name: ClassVar[str] = "elastic"

    def __post_init__(self):
        _check_common(self)
        if not float(self.break_strain) > 0.0:
            raise InputError(f"break_strain must be > 0 (inf: none), got {self.break_strain!r}")

    def parameters(self) -> dict:
        return {"name": self.name, **dataclasses.asdict(self)}


@dataclasses.dataclass(frozen=True)
class ElastoplasticBond:
    """Elastic-plastic bond with linear or multilinear hardening; plastic stretch grows the rest length.

    Elastic (k) up to ``yield_force_N``; beyond it the force follows
    F = F_y + H (d - L0 - F_y/k) with H = ``hardening_stiffness_N_m`` (0: perfectly
    plastic plateau, must be < k), or, if ``hardening_table`` is given, the piecewise
    linear curve through its points (x, y) = (stretch / yield stretch, force / F_y),
    after the implied (1, 1), continued with the last slope; every segment's slope must
    stay below the elastic one (dy/dx < 1). Unloading is elastic from the plastic rest
    length, so a broken film stays stretched. Fails at F > ``break_force_N`` or at a
    total strain (d - L0)/L0 > ``break_strain``.
    """

    stiffness_N_m: float
    yield_force_N: float
    hardening_stiffness_N_m: float = 0.0
    break_force_N: float = math.inf
    break_strain: float = math.inf
    compression: bool = False
    hardening_table: tuple | None = None
    name: ClassVar[str] = "elastoplastic"

    def __post_init__(self):
        _check_common(self)
        require_finite_positive("yield_force_N", self.yield_force_N, "N")
        require_range("hardening_stiffness_N_m", self.hardening_stiffness_N_m, 0.0, self.stiffness_N_m, "N/m", hi_open=True)
        if not float(self.break_strain) > 0.0:
            raise InputError(f"break_strain must be > 0 (inf: none), got {self.break_strain!r}")
        if self.hardening_table is not None:
            object.__setattr__(self, "hardening_table", validate_hardening_table(self.hardening_table))

    def table_array(self) -> np.ndarray:
        """(n, 2) points of the multilinear backbone including (1, 1); empty for linear hardening."""
        if self.hardening_table is None:
            return np.zeros((0, 2))
        return np.array([(1.0, 1.0), *self.hardening_table], dtype=np.float64)

    def parameters(self) -> dict:
        return {"name": self.name, **dataclasses.asdict(self)}


@dataclasses.dataclass(frozen=True)
class ViscoelasticBond:
    """Kelvin-Voigt bond (spring k in parallel with a dashpot c), optionally plus a Maxwell arm.

    F = k s + c ds/dt + F_M, where the Maxwell arm (spring k_M in series with a
    dashpot, relaxation time tau = c_M/k_M) follows dF_M/dt = k_M ds/dt - F_M/tau.
    ``damping_N_s_m`` is c [N s/m]; ``maxwell_stiffness_N_m`` k_M [N/m];
    ``maxwell_time_s`` tau [s] (0: no arm). A faster pull gives a stiffer response.
    """

    stiffness_N_m: float
    damping_N_s_m: float = 0.0
    break_force_N: float = math.inf
    maxwell_stiffness_N_m: float = 0.0
    maxwell_time_s: float = 0.0
    compression: bool = False
    name: ClassVar[str] = "viscoelastic"

    def __post_init__(self):
        _check_common(self)
        require_range("damping_N_s_m", self.damping_N_s_m, 0.0, math.inf, "N s/m", hi_open=True)
        require_range("maxwell_stiffness_N_m", self.maxwell_stiffness_N_m, 0.0, math.inf, "N/m", hi_open=True)
        require_range("maxwell_time_s", self.maxwell_time_s, 0.0, math.inf, "s", hi_open=True)

    def parameters(self) -> dict:
        return {"name": self.name, **dataclasses.asdict(self)}


def validate_hardening_table(table) -> tuple:
    """Check a multilinear hardening table: points (x > 1 increasing, y >= 0), slopes in [0, 1) after (1, 1)."""
    try:
        pts = [(float(x), float(y)) for x, y in table]
    except (TypeError, ValueError):
        raise InputError(f"hardening_table must be a list of (stretch/yield stretch, force/yield force) pairs, got {table!r}") from None
    if not pts:
        raise InputError("hardening_table needs at least one point after the yield point (1, 1)")
    prev = (1.0, 1.0)
    for x, y in pts:
        if not (math.isfinite(x) and math.isfinite(y)) or x <= prev[0]:
            raise InputError(f"hardening_table: stretch ratios must be finite and increase past 1, got {pts}")
        slope = (y - prev[1]) / (x - prev[0])
        if not (-1e-12 <= slope < 1.0):
            raise InputError(f"hardening_table: each segment's slope must be in [0, 1) (below the elastic slope), got {slope:.3g} at x = {x:g}")
        prev = (x, y)
    return tuple(pts)


BOND_LAWS = {cls.name: cls for cls in (ElasticBond, ElastoplasticBond, ViscoelasticBond)}


@dataclasses.dataclass(frozen=True)
class Anisotropy:
    """Direction-dependent bond stiffness and strength: machine direction (x, MD) vs transverse (y, TD).

    A bond at angle theta to x gets factor f(theta) = f_MD cos^2 + f_TD sin^2 on its
    stiffness (and likewise on its breaking force). For the symmetric lattice use
    :func:`anisotropic_symmetric_stiffness` to pick k_MD, k_TD, k_diag that give
    target moduli in both directions.
    """

    md_stiffness_factor: float = 1.0
    td_stiffness_factor: float = 1.0
    md_strength_factor: float = 1.0
    td_strength_factor: float = 1.0
    diagonal_stiffness_factor: float | None = None

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not None:
                require_finite_positive(f.name, v)

    def factors(self, bond_direction: np.ndarray, values_md: float, values_td: float, diagonal: float | None) -> np.ndarray:
        c2 = bond_direction[:, 0] ** 2 / np.maximum(np.sum(bond_direction[:, :2] ** 2, axis=1), 1e-300)
        out = values_md * c2 + values_td * (1.0 - c2)
        if diagonal is not None:
            diag = np.abs(c2 - 0.5) < 0.25  # neither along x nor along y
            out = np.where(diag, diagonal, out)
        return out


def anisotropic_symmetric_stiffness(md_modulus_2d_N_m: float, td_modulus_2d_N_m: float, diagonal_stiffness_N_m: float):
    """Bond stiffnesses (k_x, k_y) of the symmetric lattice for target membrane moduli E_MD D, E_TD D [N/m].

    Continuum constants of the symmetric lattice with axial bonds k_x (along x),
    k_y (along y) and diagonals k_d: C11 = k_x + k_d/2, C22 = k_y + k_d/2,
    C12 = C66 = k_d/2. Uniaxial moduli: E_MD D = C11 - C12^2/C22, E_TD D = C22 - C12^2/C11.
    Solved for k_x, k_y by fixed-point iteration (k_d chosen by the caller).
    """
    emd = require_finite_positive("md_modulus_2d_N_m", md_modulus_2d_N_m, "N/m")
    etd = require_finite_positive("td_modulus_2d_N_m", td_modulus_2d_N_m, "N/m")
    kd = require_finite_positive("diagonal_stiffness_N_m", diagonal_stiffness_N_m, "N/m")
    c12 = kd / 2.0
    c11, c22 = emd + c12, etd + c12
    for _ in range(200):
        c11, c22 = emd + c12**2 / c22, etd + c12**2 / c11
    kx, ky = c11 - kd / 2.0, c22 - kd / 2.0
    if kx <= 0.0 or ky <= 0.0:
        raise InputError("diagonal_stiffness_N_m too large for these moduli: axial bond stiffness would be <= 0")
    return kx, ky


@dataclasses.dataclass(frozen=True)
class StrengthScatter:
    """Seeded Weibull scatter of the per-bond breaking force.

    Each bond's F_max is multiplied by a Weibull(m) variate scaled to mean 1
    (m = ``weibull_modulus``; larger m, less scatter). Same seed, same strengths.
    """

    weibull_modulus: float = 10.0
    seed: int = 0

    def __post_init__(self):
        require_range("weibull_modulus", self.weibull_modulus, 0.5, 1000.0)
        if int(self.seed) != self.seed or self.seed < 0:
            raise InputError(f"seed must be a non-negative integer, got {self.seed!r}")

    def factors(self, bond_count: int) -> np.ndarray:
        rng = np.random.default_rng(int(self.seed))
        m = float(self.weibull_modulus)
        return rng.weibull(m, bond_count) / math.gamma(1.0 + 1.0 / m)
