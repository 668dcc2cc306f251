"""Puncture test (ASTM F1306): a hemispherical probe driven through film clamped over a circular opening.

The film (the paper's lattice) is clamped on every node at or beyond the radius a of a
34.9 mm opening (all DOFs); a probe of 3.2 mm diameter (``--probe-diameter-mm 1``: the
needle of the Chinese puncture method, GB/T 10004-style) starts touching the film at the
centre of the opening and moves down (-z) at 25 mm/min (times the speed-up). Contact is
the projection of mulchwarp.bodies (nodes and facets against the probe's mesh), gravity
off. The run stops when the film is perforated: after bonds broke, the probe force has
fallen below 10 % of its peak.

Reported: the probe force and its travel (curve.csv: ``force_N``, ``displacement_m``; the
ring's reaction ``force_anchor_N``), the maximum force, the travel at the maximum and at
perforation, the energy to perforation, where the first bond broke (radius / a), the
largest penetration of the film into the probe (``max_penetration_m``), and, before any
bond breaks, the fit F = C delta^3 over deflections of 5-30 % of a against the membrane
solution for a point load on a clamped circular membrane (Komaragiri, Begley and Simmonds
2005): F = q^3 E D delta^3 / a^2, q = 1 / (1.05 - 0.15 nu - 0.16 nu^2), and the force
against the membrane solution for the probe's sphere (Begley and Mackin 2004, solved by
mulchwarp.membrane) at 5, 10, 20 and 30 % of a, both with the lattice's membrane modulus
E D = 4k/3 and nu = 1/3 (docs/physics.md).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..bodies import Motion, sphere
from ..config import FilmRunConfig
from ..errors import InputError, require_finite_positive
from ..fields import MM, MM_PER_MIN, param
from ..film import rectangle_film
from ..membrane import point_load_force_N, sphere_indentation
from ..outputs import contact_warning, pick_frames, plot_curve, plot_morphology
from ..protocol import ProtocolSetup, ProtocolSpec, common_summary, compare_reference
from . import Protocol, register

log = logging.getLogger(__name__)

STANDARD_SPEED_M_S = 25e-3 / 60.0  # ASTM F1306: 25 mm/min
THEORY_WINDOW = (0.05, 0.30)  # deflection / opening radius of the membrane comparison


@dataclasses.dataclass(frozen=True)
class PunctureConfig(FilmRunConfig):
    """Puncture test inputs (SI); defaults ASTM F1306 with the paper's film."""

    unused: ClassVar[dict] = {"approach_pace": "the probe starts touching the film: there is no approach to speed up (--pace-max "
                                                "paces the push)"}

    opening_diameter_m: float = param(34.9e-3, "--opening-mm", MM, "diameter of the clamped opening [mm] (default 34.9)",
                                      kind="positive", group="protocol")  # fmt: skip
    probe_diameter_m: float = param(3.2e-3, "--probe-diameter-mm", MM, "diameter of the hemispherical probe tip [mm] (default 3.2; 1: needle)",
                                    kind="positive", group="protocol")  # fmt: skip
    probe_speed_m_s: float = param(STANDARD_SPEED_M_S, "--speed-mm-min", MM_PER_MIN, "probe speed [mm/min] (default 25), before --speedup",
                                   kind="positive", group="protocol")  # fmt: skip
    max_displacement_m: float = param(0.030, "--max-displacement-mm", MM, "stop at this probe travel [mm] (default 30)",
                                      kind="positive", group="protocol")  # fmt: skip
    probe_friction: float = param(0.0, "--probe-friction", 1.0, "Coulomb friction between probe and film (default 0)",
                                  kind="nonnegative", group="protocol")  # fmt: skip
    dt_safety: float = param(0.45, None, 1.0, "dt = dt_safety x the stable limit when dt_s is not given (puncture: 0.45, see docs/puncture.md)",
                             group="numerics")  # fmt: skip

    def __post_init__(self):
        super().__post_init__()
        require_finite_positive("opening_diameter_m", self.opening_diameter_m, "m")
        require_finite_positive("probe_diameter_m", self.probe_diameter_m, "m")
        if self.opening_diameter_m < 4 * self.spacing_m:
            raise InputError(f"opening_diameter_m must be at least 4 spacings ({4 * self.spacing_m:g} m), got {self.opening_diameter_m:g}")
        if self.probe_diameter_m >= 0.5 * self.opening_diameter_m:
            raise InputError(f"probe_diameter_m must be below half the opening ({0.5 * self.opening_diameter_m:g} m), got {self.probe_diameter_m:g}")


PunctureSetup = ProtocolSetup


def build(config: PunctureConfig | None = None) -> PunctureSetup:
    """The film over the opening, the ring clamp, the probe, model, solver and spec (nothing runs)."""
    cfg = config or PunctureConfig()
    a = 0.5 * cfg.opening_diameter_m
    cells = int(math.ceil((cfg.opening_diameter_m + 4 * cfg.spacing_m) / cfg.spacing_m))
    cells += cells % 2  # an even count: a grid node at the centre
    side = cells * cfg.spacing_m
    film = rectangle_film(side, side, cfg.spacing_m, cfg.topology)
    centre = np.array([0.5 * side, 0.5 * side, 0.0])
    builder = cfg.model_builder(film, cfg.opening_diameter_m)
    radius = np.linalg.norm(film.node_pos_m[:, :2] - centre[:2], axis=1)
    builder.add_clamp("ring", np.flatnonzero(radius >= a - 1e-9 * a), "xyz")
    r_probe = 0.5 * cfg.probe_diameter_m
    tip = centre + np.array([0.0, 0.0, r_probe + builder.material.node_radius_m])  # touching the film at the start
    speed = cfg.probe_speed_m_s * cfg.speedup
    builder.add_body("probe", sphere(r_probe, tip), Motion(velocity_m_s=(0.0, 0.0, -speed), pivot_m=tuple(tip)), friction=cfg.probe_friction)
    model = builder.finalize(cfg.device)
    solver, dt = cfg.solver_and_dt(model)
    stop = Perforation()
    spec = ProtocolSpec(
        name="puncture",
        model=model,
        solver=solver,
        control=model.control(),
        pull_clamp=None,
        anchor_clamp="ring",
        clamp_velocity_m_s={"ring": (0.0, 0.0, 0.0)},
        gauge_length_m=a,  # "elongation" = deflection / opening radius
        dt_s=dt,
        max_elongation=cfg.max_displacement_m / a,
        end_message=f"the probe went its largest travel, {cfg.max_displacement_m * 1e3:g} mm, without perforating the film",
        frame_count=cfg.frames,
        pace_max=cfg.pace_max,
        usd_every=cfg.usd_every,
        dense_until_elongation=THEORY_WINDOW[1],
        dense_factor=2,
        columns={"film_min_z_m": lambda ctx: float(ctx.node_pos_m[:, 2].min())},
        stop_rule=stop,
        stop_every_row=True,
        load_body="probe",
        body_velocity_m_s={"probe": (0.0, 0.0, -speed)},
    )
    return ProtocolSetup(cfg, film, model, solver, spec.control, spec)


class Perforation:
    """Stop rule: after bonds broke, the probe force fell below 10 % of its peak (the probe went through)."""

    def __init__(self, fraction: float = 0.1):
        self.fraction = fraction

    def __call__(self, ctx) -> str | None:
        force = ctx.row[3]
        if ctx.peak_force_N > 0 and force < self.fraction * ctx.peak_force_N:
            return f"perforated: the probe force fell below {100 * self.fraction:g}% of its peak after bonds broke"
        return None


LATTICE_POISSON = 1.0 / 3.0  # the symmetric lattice's Poisson ratio (docs/physics.md)
THEORY_DEPTHS = (0.05, 0.10, 0.20, 0.30)  # deflection / opening radius where the run is compared with the sphere solution


def lattice_membrane_modulus_N_m(bond_stiffness_N_m: float) -> float:
    """E D [N/m] of the symmetric lattice with bonds of stiffness k: 4k/3 (docs/physics.md)."""
    return 4.0 * bond_stiffness_N_m / 3.0


def membrane_coefficient_N_m3(bond_stiffness_N_m: float, opening_radius_m: float, poisson: float = LATTICE_POISSON) -> float:
    """C of F = C delta^3 for a point load at the centre of a clamped circular membrane (Komaragiri et al. 2005)."""
    return float(point_load_force_N(1.0, opening_radius_m, lattice_membrane_modulus_N_m(bond_stiffness_N_m), poisson))


def sphere_membrane_theory(bond_stiffness_N_m: float, opening_radius_m: float, indenter_radius_m: float, d, f, intact) -> dict | None:
    """The run against a frictionless sphere on the clamped membrane of the lattice's E D and nu (Begley and Mackin
    2004; mulchwarp.membrane): the run's force over the theory's at THEORY_DEPTHS (rows before any break), the same
    fit F = C d^3 of both over THEORY_WINDOW, and the theory's curve (for the plot and replot)."""
    a = opening_radius_m
    e2d = lattice_membrane_modulus_N_m(bond_stiffness_N_m)
    curve_d = np.linspace(0.02, 0.40, 39) * a
    window = intact & (d >= THEORY_WINDOW[0] * a) & (d <= THEORY_WINDOW[1] * a)
    reached = d[intact].max() if intact.any() else 0.0
    depths = [q * a for q in THEORY_DEPTHS if q * a <= reached]
    try:  # one sweep of the contact radius serves every depth asked for
        theory = sphere_indentation(np.concatenate([curve_d, depths, d[window]]), a, indenter_radius_m, e2d, LATTICE_POISSON)["force_N"]
    except InputError:  # a sphere too large for the opening to be followed that deep
        return None
    except (ValueError, ArithmeticError) as exc:  # the theory is a report: a failed solve must not lose the run's summary
        log.warning("membrane solution for the sphere not computed: %s", exc)
        return None
    curve_f, at_f, window_f = np.split(theory, [len(curve_d), len(curve_d) + len(depths)])
    at = {f"{q / a:g}": float(np.interp(q, d[intact], f[intact])) / float(t) for q, t in zip(depths, at_f)}
    fitted = None
    if window.sum() >= 3:
        dw = d[window]
        fitted = float(np.sum(f[window] * dw**3) / np.sum(dw**6)) / float(np.sum(window_f * dw**3) / np.sum(dw**6))
    return {
        "theory": "frictionless sphere on a clamped circular membrane (Foppl-Hencky), Begley and Mackin (2004), solved by "
                  "mulchwarp.membrane.sphere_indentation; E D = 4k/3, nu = 1/3, sphere radius = probe + node radius",
        "indenter_radius_m": indenter_radius_m,
        "run_over_theory_at_deflection_over_radius": at,
        "max_abs_deviation": max((abs(v - 1.0) for v in at.values()), default=None),
        "fitted_over_theory": fitted,
        "curve_depth_m": curve_d.tolist(),
        "curve_force_N": [float(v) for v in curve_f],
    }  # fmt: skip


def summarize(setup: PunctureSetup, result, resolved: dict, reference, out: Path) -> dict:
    cfg, model = setup.config, setup.model
    a = 0.5 * cfg.opening_diameter_m
    d, f = result.column("displacement_m"), result.column("force_N")
    broken = result.column("broken_bonds")
    ipk = int(np.argmax(f)) if f.size else 0
    peak = float(f[ipk]) if f.size else 0.0
    perforated = result.status == "separated"
    end = len(f) if not perforated else int(np.searchsorted(d, (result.separation_elongation or 0.0) * a)) + 1
    energy = float(np.trapezoid(f[:end], d[:end])) if f.size > 1 else 0.0
    intact = broken == 0
    window = intact & (d >= THEORY_WINDOW[0] * a) & (d <= THEORY_WINDOW[1] * a)
    membrane = None
    if window.sum() >= 3:
        c_fit = float(np.sum(f[window] * d[window] ** 3) / np.sum(d[window] ** 6))
        c_th = membrane_coefficient_N_m3(model.bond_law.stiffness_N_m, a)
        membrane = {
            "window_deflection_over_radius": list(THEORY_WINDOW),
            "rows": int(window.sum()),
            "fitted_C_N_per_m3": c_fit,
            "theory_C_N_per_m3": c_th,
            "fitted_over_theory": c_fit / c_th,
            "theory": "point load on a clamped circular membrane, Komaragiri, Begley and Simmonds (2005): F = q^3 E D delta^3 / a^2",
            "rms_relative_misfit": float(np.sqrt(np.mean((f[window] - c_fit * d[window] ** 3) ** 2)) / max(float(f[window].max()), 1e-300)),
            "sphere": sphere_membrane_theory(model.bond_law.stiffness_N_m, a, 0.5 * cfg.probe_diameter_m + model.node_radius_m, d, f, intact),
        }
    first = result.first_break
    radial = None
    if first is not None:
        side = setup.film.bounds_m[1, 0]
        mid = np.asarray(first["rest_midpoint_m"])
        radial = float(np.linalg.norm(mid[:2] - 0.5 * side) / a)
    pen = result.column("max_penetration_m")
    summary = {
        **common_summary(result, model, peak, resolved, out),
        "max_force_N": peak,
        "displacement_at_max_force_m": float(d[ipk]) if d.size else 0.0,
        "perforated": perforated,
        "displacement_at_perforation_m": float(d[end - 1]) if perforated else None,
        "energy_to_perforation_J": energy if perforated else None,
        "energy_to_end_J": energy,
        "first_break": first,
        "first_break_radius_over_opening_radius": radial,
        "max_penetration_m": float(pen.max()) if pen.size else 0.0,
        "max_penetration_over_thickness": float(pen.max()) / cfg.thickness_m if pen.size else 0.0,
        "opening_radius_m": a,
        "probe_radius_m": 0.5 * cfg.probe_diameter_m,
        "membrane": membrane,
    }
    if reference is not None:
        summary["reference"] = compare_reference(reference, d, f, a, result.separation_elongation)
    return summary


def write_pictures(setup: PunctureSetup, result, summary: dict, out: Path, reference=None) -> None:
    d, f = result.column("displacement_m"), result.column("force_N")
    if not f.size:
        return
    cfg = setup.config
    law = summary["bond_law"]
    title = f"virtual puncture (ASTM F1306): {1e3 * cfg.probe_diameter_m:g} mm probe, {law['name']} bonds, " \
            f"{'with' if law['compression'] else 'no'} compression"  # fmt: skip
    ann = [(f"max {summary['max_force_N']:.3g} N", summary["displacement_at_max_force_m"], summary["max_force_N"])]
    extra = None
    if summary.get("membrane"):
        c = summary["membrane"]["theory_C_N_per_m3"]
        dd = np.linspace(0.0, min(d.max(), 0.4 * summary["opening_radius_m"]), 100)
        extra = {"membrane theory (point load)": (dd, c * dd**3)}
        sph = summary["membrane"].get("sphere")
        if sph:
            cd, cf = np.asarray(sph["curve_depth_m"]), np.asarray(sph["curve_force_N"])
            keep = cd <= max(dd[-1], cd[0])
            extra[f"membrane theory ({1e3 * sph['indenter_radius_m']:.3g} mm sphere, Begley-Mackin)"] = (cd[keep], cf[keep])
    ref = None if reference is None else (reference.displacement_m, reference.force_N)
    plot_curve(out / "curve.png", d, f, title, ann, ref, ylabel="probe force [N]", extra=extra, warning=contact_warning(summary))
    if summary.get("membrane"):
        plot_membrane(out / "membrane.png", d, f, result.column("broken_bonds") == 0, summary, title)
    if result.frames:
        last = result.frames[-1].elongation
        imax = summary["displacement_at_max_force_m"] / summary["opening_radius_m"]
        targets = [0.0, 0.5 * imax, imax, last]
        labels = ["start", f"{1e3 * 0.5 * summary['displacement_at_max_force_m']:.1f} mm", f"{1e3 * summary['displacement_at_max_force_m']:.1f} mm (max force)",
                  f"{1e3 * last * summary['opening_radius_m']:.1f} mm (end)"]  # fmt: skip
        frames = pick_frames(result.frames, targets, labels)
        load = setup.model.bond_load_per_strain_np
        plot_morphology(out / "side.png", setup.film, frames, title + " (side, x-z; the probe grey)", view=(0, 2), bond_load_per_strain=load,
                        model=setup.model)  # fmt: skip
        plot_morphology(out / "top.png", setup.film, frames, title + " (top, x-y)", view=(0, 1), bond_load_per_strain=load)


def plot_membrane(path: Path, d, f, intact, summary: dict, title: str) -> None:
    """membrane.png: the run before any break against the membrane solutions (point load, the probe's sphere) over
    2-40 % of the opening radius, log-log, the comparison window shaded; below, the run over the sphere solution."""
    from ..outputs import _pyplot, _save

    m = summary["membrane"]
    sph, a = m.get("sphere"), summary["opening_radius_m"]
    plt = _pyplot()
    fig, (ax, ratio) = plt.subplots(2, 1, figsize=(7.5, 6.4), sharex=True, gridspec_kw={"height_ratios": [3, 1.4]})
    keep = intact & (d > 0.02 * a) & (d <= 0.40 * a)
    ax.loglog(d[keep] / a, f[keep], lw=1.6, label="mulchwarp (before any break)")
    dd = np.geomspace(0.02, 0.40, 60) * a
    ax.loglog(dd / a, m["theory_C_N_per_m3"] * dd**3, lw=1.0, ls="--", label="membrane, point load (Komaragiri et al. 2005)")
    if sph:
        cd, cf = np.asarray(sph["curve_depth_m"]), np.asarray(sph["curve_force_N"])
        ax.loglog(cd / a, cf, lw=1.0, label=f"membrane, {1e3 * sph['indenter_radius_m']:.3g} mm sphere (Begley and Mackin 2004)")
        inside = keep & (d <= cd[-1]) & (d >= cd[0])
        ratio.semilogx(d[inside] / a, f[inside] / np.interp(d[inside], cd, cf), lw=1.4, color="tab:blue")
        for q, v in sph["run_over_theory_at_deflection_over_radius"].items():
            ratio.plot([float(q)], [v], "o", ms=4, color="tab:green")
    for axis in (ax, ratio):
        axis.axvspan(*THEORY_WINDOW, color="tab:orange", alpha=0.1)
        axis.grid(alpha=0.3, which="both")
    ratio.axhspan(0.9, 1.1, color="tab:green", alpha=0.08)
    ratio.axhline(1.0, color="k", lw=0.8)
    ratio.set_ylim(0.8, 1.2)
    ratio.set_ylabel("run / sphere theory")
    ratio.set_xlabel("probe travel / opening radius")
    ax.set_ylabel("probe force [N]")
    ax.set_title(title + "\nmembrane theory with the lattice's E D = 4k/3, nu = 1/3 (shaded: the 5-30 % window)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def format_summary(summary: dict) -> str:
    def f(v, scale=1.0, unit=""):
        return "-" if v is None else f"{v * scale:.4g}{unit}"

    m = summary.get("membrane") or {}
    return "\n".join([
        f"status: {summary['status']} ({summary['message']})",
        f"max probe force {f(summary['max_force_N'], unit=' N')} at {f(summary['displacement_at_max_force_m'], 1e3, ' mm')}; "
        f"perforated: {summary['perforated']} at {f(summary['displacement_at_perforation_m'], 1e3, ' mm')}, "
        f"energy {f(summary['energy_to_perforation_J'], 1e3, ' mJ')}",
        f"first break at {f(summary['first_break_radius_over_opening_radius'])} of the opening radius",
        f"membrane fit F = C d^3 over 5-30% of a: C / theory = {f(m.get('fitted_over_theory'))} (point load), "
        f"{f((m.get('sphere') or {}).get('fitted_over_theory'))} (the probe's sphere)",
        f"largest penetration into the probe: {f(summary['max_penetration_m'], 1e6, ' um')} "
        f"({f(summary['max_penetration_over_thickness'], 100, '%')} of the thickness)",
        f"{summary['steps']} steps in {summary['wall_time_s']:.1f} s = {f(summary['steps_per_second'])} steps/s on {summary['device']}",
    ])  # fmt: skip


PROTOCOL = register(
    Protocol(
        name="puncture",
        title="puncture (ASTM F1306; --probe-diameter-mm 1: GB/T 10004-style needle)",
        help="probe puncture of film clamped over a circular opening (ASTM F1306)",
        config_cls=PunctureConfig,
        build=build,
        summarize=summarize,
        write_pictures=write_pictures,
        format_summary=format_summary,
        headline=("max_force_N", "displacement_at_max_force_m", "energy_to_perforation_J"),
        animation_view="side",
    )
)
run = PROTOCOL.run
