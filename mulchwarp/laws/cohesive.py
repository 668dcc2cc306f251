"""Cohesive (bilinear softening) bond: strength and fracture energy, mesh-objective by construction.

The paper's elastic-brittle bond dissipates 0.5 F_max^2 / k when it breaks, which
shrinks with the spacing u, so its tear force depends on u. Here each bond
softens after its peak and dissipates a fixed share of the film's fracture
energy G_c [J/m^2]. docs/physics.md ("Cohesive bonds") derives the scaling for
the symmetric lattice; in short:

* peak force F_0 = (3/4) sigma D L_b (L_b: the bond's length): every bond reaches
  its peak at the film strain sigma / E of the compression lattice (E D = 4k/3),
  so uniaxial strength is sigma whatever the direction of the load;
* fracture energy per bond E_b = G_c D L_b / (1 + sqrt 2): a straight crack along
  a lattice axis cuts 1/u axial and 2/u diagonal bonds per unit length, one along
  a diagonal sqrt 2 / u of each, and both sums give exactly G_c D;
* so the separation stretch s_f = 2 E_b / F_0 = 8 G_c / (3 (1 + sqrt 2) sigma) is
  the same for every bond and every u: the crack opening of the film, not of the mesh.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
import warp as wp

from mulchwarp import kernels

from ..errors import InputError, require_finite_positive
from ..fields import param
from . import BondLaw, launch_common, register

SQRT2 = math.sqrt(2.0)
RESOLVED_CELLS = 8.0  # separation stretch / spacing at which the lattice resolves the crack opening (docs/tear.md)
RESOLVED_PEAK_STRAIN = 1.3  # peak strain F_0 / (k u) = sigma / E above which the crack's neighbours barely soften (docs/tear.md)


@register
@dataclasses.dataclass(frozen=True)
class CohesiveBond(BondLaw):
    """Bilinear cohesive bond: elastic to F_0, linear softening to zero at s_f, secant unloading.

    Attributes:
        stiffness_N_m: k [N/m].
        strength_Pa: film tensile strength sigma [Pa] (uniaxial, compression lattice).
        fracture_energy_J_m2: G_c [J/m^2], energy per unit crack area.
        thickness_m: film thickness D [m].
        spacing_m: grid spacing u [m] (``break_force_N`` is the peak force of a bond of length u).
        compression: bonds also push when shorter than rest (undamaged).
    """

    stiffness_N_m: float
    strength_Pa: float
    fracture_energy_J_m2: float
    thickness_m: float
    spacing_m: float
    compression: bool = False
    name: ClassVar[str] = "cohesive"
    summary: ClassVar[str] = "bilinear softening set by strength and fracture energy G_c (mesh-objective)"
    config_fields: ClassVar[dict] = {
        "cohesive_strength_Pa": (float, param(16e6, "--cohesive-strength-mpa", 1e6,
                                              "cohesive: film tensile strength sigma [MPa]", kind="positive", group="law")),
        "fracture_energy_J_m2": (float, param(6e4, "--fracture-energy-j-m2", 1.0,
                                              "cohesive: fracture energy G_c [J/m^2]", kind="positive", group="law")),
    }  # fmt: skip

    def __post_init__(self):
        require_finite_positive("strength_Pa", self.strength_Pa, "Pa")
        require_finite_positive("fracture_energy_J_m2", self.fracture_energy_J_m2, "J/m^2")
        require_finite_positive("thickness_m", self.thickness_m, "m")
        require_finite_positive("spacing_m", self.spacing_m, "m")
        super().__post_init__()

    @property
    def break_force_N(self) -> float:
        """Peak force F_0 of a bond of length u [N]."""
        return 0.75 * float(self.strength_Pa) * float(self.thickness_m) * float(self.spacing_m)

    @property
    def separation_stretch_m(self) -> float:
        """s_f [m], the same for every bond (without strength scatter)."""
        return 8.0 * float(self.fracture_energy_J_m2) / (3.0 * (1.0 + SQRT2) * float(self.strength_Pa))

    @classmethod
    def check_config(cls, cfg) -> None:
        require_finite_positive("cohesive_strength_Pa", cfg.cohesive_strength_Pa, "Pa")
        require_finite_positive("fracture_energy_J_m2", cfg.fracture_energy_J_m2, "J/m^2")

    @classmethod
    def from_config(cls, cfg, stiffness_N_m: float, break_force_N: float) -> CohesiveBond:
        return cls(stiffness_N_m, cfg.cohesive_strength_Pa, cfg.fracture_energy_J_m2, cfg.thickness_m, cfg.spacing_m, cfg.compression)

    def bond_break_force(self, bonds) -> np.ndarray:
        return bonds.break_force_N * bonds.initial_length_m / float(self.spacing_m)  # F_0 proportional to L_b

    def model_arrays(self, bonds, device) -> dict:
        peak = bonds.break_force_N  # already per bond (bond_break_force applied by the builder)
        energy = float(self.fracture_energy_J_m2) * float(self.thickness_m) * bonds.initial_length_m / (1.0 + SQRT2)
        s_f = 2.0 * energy / peak
        s_0 = peak / bonds.stiffness_N_m
        if np.any(s_f <= s_0):
            need = float(np.max(s_0 / s_f)) * float(self.fracture_energy_J_m2)
            raise InputError(
                f"fracture_energy_J_m2 = {self.fracture_energy_J_m2:g} J/m^2 is too small for strength {self.strength_Pa:g} Pa at "
                f"spacing {self.spacing_m:g} m: a bond would snap back (separation stretch {s_f.min():.3g} m <= peak stretch "
                f"{s_0.max():.3g} m); use fracture_energy_J_m2 > {need:.3g} or a finer spacing"
            )
        return {"bond_separation_stretch": wp.array(s_f, dtype=wp.float64, device=device)}

    def initial_state(self, model) -> dict:
        return {"bond_max_stretch": wp.zeros(model.bond_count, dtype=wp.float64, device=model.device)}  # damage [m]

    def diagnostics(self, model, dt_s: float) -> dict:
        """How well the lattice resolves this film's tear (docs/tear.md, "A resolved tear"): the separation stretch
        in cells s_f / u and the peak strain F_0 / (k u) = sigma / E; below about 8 cells or a peak strain of 1.3, tear
        forces run above the force G_c predicts (measured: +27-42 % at 4.4 cells, +13-18 % at peak strain 0.87)."""
        cells = self.separation_stretch_m / float(self.spacing_m)
        peak_strain = self.break_force_N / (float(self.stiffness_N_m) * float(self.spacing_m))
        out = {"separation_stretch_over_spacing": cells, "peak_strain": peak_strain}
        notes = []
        if cells < RESOLVED_CELLS:
            notes.append(f"cohesive law: the separation stretch is only {cells:.3g} spacings (under {RESOLVED_CELLS:g}), so the "
                         f"lattice does not resolve the crack opening and tear forces run high; use a spacing <= "
                         f"{self.separation_stretch_m / RESOLVED_CELLS * 1e3:.3g} mm")  # fmt: skip
        if peak_strain < RESOLVED_PEAK_STRAIN:
            notes.append(f"cohesive law: the peak strain sigma/E is {peak_strain:.3g} (under {RESOLVED_PEAK_STRAIN:g}), so bonds beside "
                         "a crack soften too and tear forces run above the force G_c predicts")  # fmt: skip
        if notes:
            out["warnings"] = notes
        return out

    def launch(self, model, state_in, state_out, node_force, energy, mode: int, dt_s: float) -> None:
        state_args, fail_out = launch_common(model, state_in, state_out, mode)
        wp.launch(
            kernels.bond_forces_cohesive,
            dim=model.bond_count,
            inputs=[model.bond_nodes, model.bond_params, model.law_arrays["bond_separation_stretch"], int(self.compression), mode,
                    *state_args, state_in.bond_max_stretch],
            outputs=[*fail_out, state_out.bond_max_stretch, node_force, energy],
            device=model.device,
        )  # fmt: skip

    def parameters(self) -> dict:
        return {**super().parameters(), "peak_force_N": self.break_force_N, "separation_stretch_m": self.separation_stretch_m}


def bond_energy_J(model, state) -> tuple[np.ndarray, np.ndarray]:
    """Per-bond energy budget of a cohesive film: (dissipated [J], stored [J]), from the State alone.

    A broken bond has dissipated its whole share 0.5 F_0 s_f and stores nothing. An intact
    bond damaged to s_max > s_0 has dissipated the work done along the envelope up to s_max
    minus what its secant would give back, W_env(s_max) - 0.5 F_env(s_max) s_max, and stores
    0.5 (F_env(s_max)/s_max) s^2 at its current stretch s (0.5 k s^2 when undamaged, and in
    compression when the law carries it). External work minus the sum of both is what the
    dynamics took: Cundall damping and the kinetic energy of snaps (docs/tear.md).
    """
    law = model.bond_law
    l0, k, f0 = (model.bond_params.numpy()[:, i] for i in range(3))
    s_f = model.law_arrays["bond_separation_stretch"].numpy()
    s_0 = f0 / k
    s_max = np.minimum(state.bond_max_stretch.numpy(), s_f)
    intact = state.bond_intact()
    pos = state.node_pos.numpy()
    ij = model.bond_nodes.numpy()
    s = np.linalg.norm(pos[ij[:, 1]] - pos[ij[:, 0]], axis=1) - l0
    soft = s_max > s_0
    over = np.where(soft, s_max - s_0, 0.0)
    envelope_work = 0.5 * k * np.minimum(s_max, s_0) ** 2 + f0 * (over - 0.5 * over**2 / (s_f - s_0))
    f_env = np.where(soft, f0 * (s_f - s_max) / (s_f - s_0), k * s_max)
    damage_J = np.where(soft, envelope_work - 0.5 * f_env * s_max, 0.0)
    secant = np.where(soft, f_env / np.where(soft, s_max, 1.0), k)
    tension_J = np.where(s > 0.0, 0.5 * secant * s**2, 0.0)
    compression_J = np.where(s < 0.0, 0.5 * k * s**2, 0.0) if law.compression else 0.0
    dissipated = np.where(intact, damage_J, 0.5 * f0 * s_f)
    stored = np.where(intact, tension_J + compression_J, 0.0)
    return dissipated, stored


def trouser_tear_force_N(fracture_energy_J_m2: float, thickness_m: float, leg_stiffness_N: float) -> float:
    """Steady trouser-tear force [N] from G_c (Rivlin and Thomas 1953, extensible legs).

    Energy balance per unit tear length, legs at 180 degrees with strain e = F / S
    (S = E D w, the leg's membrane stiffness [N]): G_c D = F (2 + e), so
    F = S (sqrt(1 + G_c D / S) - 1), which tends to G_c D / 2 for stiff legs.
    """
    gd = float(fracture_energy_J_m2) * float(thickness_m)
    s = float(leg_stiffness_N)
    return s * (math.sqrt(1.0 + gd / s) - 1.0)
