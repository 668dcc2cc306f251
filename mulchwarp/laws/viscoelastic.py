"""Kelvin-Voigt bond with an optional Maxwell arm (rate dependence the paper names as missing)."""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
import warp as wp

from mulchwarp import kernels

from ..errors import require_range
from ..fields import param
from . import BondLaw, launch_common, register


@register
@dataclasses.dataclass(frozen=True)
class ViscoelasticBond(BondLaw):
    """Kelvin-Voigt bond (spring k in parallel with a dashpot c), optionally plus a Maxwell arm.

    F = k s + c ds/dt + F_M, where the Maxwell arm (spring k_M in series with a
    dashpot, relaxation time tau = c_M/k_M) follows dF_M/dt = k_M ds/dt - F_M/tau.
    ``damping_N_s_m`` is c [N s/m]; ``maxwell_stiffness_N_m`` k_M [N/m];
    ``maxwell_time_s`` tau [s] (0: no arm). A faster pull gives a stiffer response.

    The dashpot is integrated implicitly per bond (see ``bond_forces_viscoelastic``), so any
    c keeps the explicit step within sqrt(2)/2 of the elastic law's; where c dt w >> 1
    (w: the bond's inverse node mass) the dashpot force saturates at about ds/dt / (dt w),
    which the summary reports as ``dashpot_saturation`` (mass scaling lowers it).
    """

    stiffness_N_m: float
    damping_N_s_m: float = 0.0
    break_force_N: float = math.inf
    maxwell_stiffness_N_m: float = 0.0
    maxwell_time_s: float = 0.0
    compression: bool = False
    name: ClassVar[str] = "viscoelastic"
    summary: ClassVar[str] = "Kelvin-Voigt spring-dashpot, optional Maxwell arm (rate dependent)"
    rate_dependent: ClassVar[bool] = True
    config_fields: ClassVar[dict] = {
        "damping_time_s": (float, param(0.0, "--damping-time-s", 1.0, "viscoelastic: dashpot c = this x k [s]",
                                        kind="nonnegative", group="law")),
        "maxwell_ratio": (float, param(0.0, "--maxwell-ratio", 1.0, "viscoelastic: Maxwell-arm stiffness / k",
                                       kind="nonnegative", group="law")),
        "maxwell_time_s": (float, param(0.0, "--maxwell-time-s", 1.0, "viscoelastic: Maxwell relaxation time [s]",
                                        kind="nonnegative", group="law")),
    }  # fmt: skip

    def __post_init__(self):
        super().__post_init__()
        require_range("damping_N_s_m", self.damping_N_s_m, 0.0, math.inf, "N s/m", hi_open=True)
        require_range("maxwell_stiffness_N_m", self.maxwell_stiffness_N_m, 0.0, math.inf, "N/m", hi_open=True)
        require_range("maxwell_time_s", self.maxwell_time_s, 0.0, math.inf, "s", hi_open=True)

    @classmethod
    def check_config(cls, cfg) -> None:
        require_range("damping_time_s", cfg.damping_time_s, 0.0, math.inf, "s", hi_open=True)
        require_range("maxwell_ratio", cfg.maxwell_ratio, 0.0, math.inf, hi_open=True)
        require_range("maxwell_time_s", cfg.maxwell_time_s, 0.0, math.inf, "s", hi_open=True)

    @classmethod
    def from_config(cls, cfg, stiffness_N_m: float, break_force_N: float) -> ViscoelasticBond:
        return cls(
            stiffness_N_m=stiffness_N_m,
            damping_N_s_m=cfg.damping_time_s * stiffness_N_m,
            break_force_N=break_force_N,
            maxwell_stiffness_N_m=cfg.maxwell_ratio * stiffness_N_m,
            maxwell_time_s=cfg.maxwell_time_s,
            compression=cfg.compression,
        )

    def model_arrays(self, bonds, device) -> dict:
        ratio = bonds.stiffness_ratio
        visco = np.stack([float(self.damping_N_s_m) * ratio, float(self.maxwell_stiffness_N_m) * ratio,
                          np.full(ratio.size, float(self.maxwell_time_s))], axis=1)  # fmt: skip
        return {
            "bond_visco_params": wp.array(visco, dtype=wp.vec3d, device=device),  # (c, k_M, tau)
            "bond_dashpot_mobility": wp.array(dashpot_mobility(bonds), dtype=wp.float64, device=device),
        }

    def stiffness_bound(self, bond_stiffness_N_m: np.ndarray) -> np.ndarray:
        return bond_stiffness_N_m * (1.0 + float(self.maxwell_stiffness_N_m) / float(self.stiffness_N_m))

    def stable_dt_factor(self) -> float:
        # An implicit dashpot removes at most all of a bond's relative velocity per step; with the
        # springs, semi-implicit Euler then stays stable up to omega dt = sqrt(2) (docs/physics.md).
        return math.sqrt(0.5) if self.damping_N_s_m > 0.0 else 1.0

    def diagnostics(self, model, dt_s: float) -> dict:
        if self.damping_N_s_m <= 0.0:
            return {}
        c = model.law_arrays["bond_visco_params"].numpy()[:, 0]
        w = model.law_arrays["bond_dashpot_mobility"].numpy()
        return {"dashpot_saturation": float(np.max(c * dt_s * w))}

    def initial_state(self, model) -> dict:
        return {"bond_maxwell_force": wp.zeros(model.bond_count, dtype=wp.float64, device=model.device)}  # [N]

    def launch(self, model, state_in, state_out, node_force, energy, mode: int, dt_s: float) -> None:
        a = model.law_arrays
        state_args, fail_out = launch_common(model, state_in, state_out, mode)
        pos, rest = state_args[0], state_args[1:]
        wp.launch(
            kernels.bond_forces_viscoelastic,
            dim=model.bond_count,
            inputs=[model.bond_nodes, model.bond_params, a["bond_visco_params"], a["bond_dashpot_mobility"],
                    int(self.compression), mode, wp.float64(dt_s), pos, state_in.node_vel, *rest, state_in.bond_maxwell_force],
            outputs=[*fail_out, state_out.bond_maxwell_force, node_force, energy],
            device=model.device,
        )  # fmt: skip


def dashpot_mobility(bonds) -> np.ndarray:
    """(B,) w = n_i / m_i + n_j / m_j [1/kg]: each node's inverse mass shared among its n bonds (0: locked node).

    Sharing by the valence n keeps the dashpots of one node from removing more than its
    whole relative velocity in a step (a Jacobi step that cannot overshoot).
    """
    i, j = bonds.bond_nodes[:, 0], bonds.bond_nodes[:, 1]
    n = np.bincount(bonds.bond_nodes.ravel(), minlength=bonds.node_mass_kg.size).astype(np.float64)
    free = (bonds.node_dof_locked != 0b111).astype(np.float64)
    share = free * n / bonds.node_mass_kg
    return share[i] + share[j]
