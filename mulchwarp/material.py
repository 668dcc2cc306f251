"""Film material and the calibration of bond parameters from it.

Two stiffness calibrations are offered:

* :func:`paper_bond_stiffness` -- the paper's Eq. (18), ``k_n = (2/3) D E / (1 + u/W)``
  (43.3 N/m for E = 6.82 MPa, D = 1e-5 m, W = 20 mm, u = 1 mm). Its derivation
  neglects the lateral (Poisson) contraction of the strip.
* :func:`lattice_bond_stiffness` -- exact for the lattice actually built, in small
  strain, for a long strip pulled along x with free lateral edges (see
  docs/physics.md; the four free corners add an end effect of order u/L, 0.1 %
  for the paper's strip):

  symmetric lattice, bonds carrying compression::

      F = k u eps (4N/3 + 1),  N = W/u    ->   k = E D N / (4N/3 + 1)

  (membrane constants C11 = 3k/2, C12 = C66 = k/2, Poisson ratio 1/3: the affine
  state with eps_yy = -eps/3 is exactly in equilibrium, free edges included);

  symmetric lattice, tension-only bonds: the transverse bonds go slack, the
  diagonals rotate without stretching (eps_yy = -eps), only the N + 1 rows of
  axial bonds carry load::

      F = k u eps (N + 1)                  ->   k = E D N / (N + 1)

  asymmetric lattice (either law): with the shear free, the diagonals carry
  nothing and F = k u eps (N + 1) as well.

Breaking force (Eq. 2): ``F_max = sigma A`` with the equivalent area ``A = D u``
(film thickness times bond spacing: the cross-section of film one bond stands
for), :func:`break_force_from_strength`.
"""

from __future__ import annotations

import dataclasses
import math

from .errors import InputError, require_finite_positive

PAPER_YOUNGS_MODULUS_PA = 6.82e6
PAPER_THICKNESS_M = 1e-5
PAPER_WIDTH_M = 0.02
PAPER_SPACING_M = 1e-3
PE_DENSITY_KG_M3 = 920.0


@dataclasses.dataclass(frozen=True)
class FilmMaterial:
    """Bulk properties of the film (SI).

    Attributes:
        thickness_m: film thickness D [m]; node radius is D/2.
        density_kg_m3: film density [kg/m^3] (PE ~ 920).
        youngs_modulus_Pa: Young's modulus E [Pa] of the real film.
    """

    thickness_m: float = PAPER_THICKNESS_M
    density_kg_m3: float = PE_DENSITY_KG_M3
    youngs_modulus_Pa: float = PAPER_YOUNGS_MODULUS_PA

    def __post_init__(self):
        require_finite_positive("thickness_m", self.thickness_m, "m")
        require_finite_positive("density_kg_m3", self.density_kg_m3, "kg/m^3")
        require_finite_positive("youngs_modulus_Pa", self.youngs_modulus_Pa, "Pa")

    @property
    def node_radius_m(self) -> float:
        """Node sphere radius r = D/2 [m]."""
        return 0.5 * self.thickness_m

    @property
    def areal_density_kg_m2(self) -> float:
        """Mass per film area rho D [kg/m^2]."""
        return self.density_kg_m3 * self.thickness_m

    @property
    def wave_speed_m_s(self) -> float:
        """Longitudinal wave speed sqrt(E / rho) [m/s]."""
        return math.sqrt(self.youngs_modulus_Pa / self.density_kg_m3)


def paper_bond_stiffness(youngs_modulus_Pa: float, thickness_m: float, spacing_m: float, width_m: float) -> float:
    """The paper's Eq. (18): k_n = (2/3) D E / (1 + u/W) [N/m]."""
    E = require_finite_positive("youngs_modulus_Pa", youngs_modulus_Pa, "Pa")
    D = require_finite_positive("thickness_m", thickness_m, "m")
    u = require_finite_positive("spacing_m", spacing_m, "m")
    W = require_finite_positive("width_m", width_m, "m")
    return (2.0 / 3.0) * D * E / (1.0 + u / W)


def strip_load_paths(spacing_m: float, width_m: float, topology: str, compression: bool) -> float:
    """Effective number of axial bonds across a free-edge strip: F = k u eps * (this)."""
    u = require_finite_positive("spacing_m", spacing_m, "m")
    W = require_finite_positive("width_m", width_m, "m")
    n = W / u
    if topology == "symmetric":
        return 4.0 * n / 3.0 + 1.0 if compression else n + 1.0
    if topology == "asymmetric":
        return n + 1.0
    raise InputError(f"topology must be 'symmetric' or 'asymmetric' for a lattice calibration, got {topology!r}")


def lattice_bond_stiffness(
    youngs_modulus_Pa: float, thickness_m: float, spacing_m: float, width_m: float, topology: str = "symmetric", compression: bool = True
) -> float:
    """Bond stiffness [N/m] that gives the free-edge strip the modulus E in small strain (exact)."""
    E = require_finite_positive("youngs_modulus_Pa", youngs_modulus_Pa, "Pa")
    D = require_finite_positive("thickness_m", thickness_m, "m")
    paths = strip_load_paths(spacing_m, width_m, topology, compression)
    return E * D * width_m / (spacing_m * paths)


def strip_stiffness(bond_stiffness_N_m: float, spacing_m: float, width_m: float, length_m: float, topology: str, compression: bool) -> float:
    """Small-strain axial stiffness dF/dl [N/m] of a free-edge strip of this lattice (no clamp effect)."""
    k = require_finite_positive("bond_stiffness_N_m", bond_stiffness_N_m, "N/m")
    L = require_finite_positive("length_m", length_m, "m")
    return k * spacing_m * strip_load_paths(spacing_m, width_m, topology, compression) / L


def lattice_poisson_ratio(topology: str, compression: bool) -> float:
    """Small-strain Poisson ratio of the free-edge strip of this lattice (1 = lateral collapse)."""
    if topology == "symmetric":
        return 1.0 / 3.0 if compression else 1.0
    return 0.0


def break_force_from_strength(tensile_strength_Pa: float, thickness_m: float, spacing_m: float) -> float:
    """Eq. (2): F_max = sigma A with A = D u (thickness x spacing) [N]."""
    s = require_finite_positive("tensile_strength_Pa", tensile_strength_Pa, "Pa")
    D = require_finite_positive("thickness_m", thickness_m, "m")
    u = require_finite_positive("spacing_m", spacing_m, "m")
    return s * D * u


def plastic_parameters_from_film(youngs_modulus_Pa: float, yield_stress_Pa: float, tensile_strength_Pa: float, elongation_at_break: float) -> dict:
    """Elastoplastic bond parameters (config keys) from the real film's tensile numbers.

    Axial bonds follow the film strain in the affine (small-strain) picture, so the bond
    yields at the film's yield strain sigma_y/E, hardens with the film's post-yield slope
    relative to E, and fails at the film's elongation at break:

        yield_strain = sigma_y / E
        hardening_ratio = ((sigma_uts - sigma_y) / (eps_b - sigma_y/E)) / E
        break_strain = eps_b
    """
    E = require_finite_positive("youngs_modulus_Pa", youngs_modulus_Pa, "Pa")
    sy = require_finite_positive("yield_stress_Pa", yield_stress_Pa, "Pa")
    su = require_finite_positive("tensile_strength_Pa", tensile_strength_Pa, "Pa")
    eb = require_finite_positive("elongation_at_break", elongation_at_break)
    ey = sy / E
    if su < sy:
        raise InputError(f"tensile_strength_Pa must be >= yield_stress_Pa = {sy:g} Pa, got {su:g}")
    if eb <= ey:
        raise InputError(f"elongation_at_break must exceed the yield strain sigma_y/E = {ey:.4g}, got {eb:g}")
    return {"yield_strain": ey, "hardening_ratio": (su - sy) / (eb - ey) / E, "break_strain": eb}
