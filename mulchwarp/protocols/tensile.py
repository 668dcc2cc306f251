"""The paper's virtual tensile test (section 6.1; GB/T 13022-1991).

A strip W x L (20 mm x 60 mm between the clamps) lies along x. The nodes of the
end row x = 0 are fixed in all DOFs; the nodes of the row x = L move at the
(sped-up) pull speed along +x with their other DOFs blocked; all other nodes are
free; gravity is off. The run goes until no intact bond path joins the clamps
(plus a short tail that shows the spring-back) or a maximum elongation.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..calibration import model_pull_stiffness
from ..config import FilmRunConfig
from ..errors import require_finite_positive
from ..fields import MM, MM_PER_MIN, param
from ..film import rectangle_film
from ..material import strip_stiffness
from ..outputs import pick_frames, plot_curve, plot_morphology
from ..protocol import ProtocolSetup, ProtocolSpec, common_summary, compare_reference, initial_stiffness
from . import Protocol, register

log = logging.getLogger(__name__)

STANDARD_SPEED_M_S = 50e-3 / 60.0  # GB/T 13022: 50 mm/min


@dataclasses.dataclass(frozen=True)
class TensileConfig(FilmRunConfig):
    """Tensile test inputs (SI); defaults are the paper's."""

    unused: ClassVar[dict] = {"approach_pace": "the strip is held in both clamps and carries load from the first step: there is no "
                                                "approach to speed up (--pace-max paces the pull)"}

    width_m: float = param(0.02, "--width-mm", MM, "strip width W [mm] (default 20)", kind="positive", group="protocol")
    length_m: float = param(0.06, "--length-mm", MM, "length between clamps L [mm] (default 60)", kind="positive", group="protocol")
    pull_speed_m_s: float = param(STANDARD_SPEED_M_S, "--speed-mm-min", MM_PER_MIN, "standard pull speed [mm/min] (default 50), before --speedup",
                                  kind="positive", group="protocol")  # fmt: skip
    max_elongation: float = param(4.0, "--max-elongation", 1.0, "stop at this elongation (default 4 = 400%)", kind="positive", group="protocol")
    pace_max: float = param(8.0, "--pace-max", 1.0, "adaptive loading: while no bond is near breaking, load up to this many times "
                            "faster than --speedup (default 8; 1: constant speed; see docs/physics.md)", kind="positive",
                            group="numerics")  # fmt: skip

    def __post_init__(self):
        super().__post_init__()
        require_finite_positive("width_m", self.width_m, "m")
        require_finite_positive("length_m", self.length_m, "m")
        require_finite_positive("pull_speed_m_s", self.pull_speed_m_s, "m/s")
        require_finite_positive("max_elongation", self.max_elongation)


TensileSetup = ProtocolSetup  # what build() returns


def build(config: TensileConfig | None = None) -> TensileSetup:
    """Build the strip, its clamps, the model, solver and protocol spec (nothing runs)."""
    cfg = config or TensileConfig()
    film = rectangle_film(cfg.width_m, cfg.length_m, cfg.spacing_m, cfg.topology)
    builder = cfg.model_builder(film, cfg.width_m)
    builder.add_clamp("fixed", film.nodes_in_box(hi=(0.0, None, None)), "xyz")
    builder.add_clamp("moving", film.nodes_in_box(lo=(cfg.length_m, None, None)), "xyz")
    model = builder.finalize(cfg.device)
    solver, dt = cfg.solver_and_dt(model)
    speed = cfg.pull_speed_m_s * cfg.speedup
    control = model.control()
    widths = _ColumnWidths(film, cfg.length_m)
    spec = ProtocolSpec(
        name="tensile",
        model=model,
        solver=solver,
        control=control,
        pull_clamp="moving",
        anchor_clamp="fixed",
        clamp_velocity_m_s={"fixed": (0.0, 0.0, 0.0), "moving": (speed, 0.0, 0.0)},
        gauge_length_m=cfg.length_m,
        dt_s=dt,
        max_elongation=cfg.max_elongation,
        frame_count=cfg.frames,
        pace_max=cfg.pace_max,
        usd_every=cfg.usd_every,
        columns={"mid_width_ratio": widths.mid_ratio, "min_width_ratio": widths.min_ratio},
    )
    return ProtocolSetup(cfg, film, model, solver, control, spec)


class _ColumnWidths:
    """Width (y extent) of each grid column of the strip, relative to the initial width."""

    def __init__(self, film, length_m: float):
        x = film.node_pos_m[:, 0] / film.spacing_m
        col = np.round(x).astype(np.int64)
        on_grid = np.abs(x - col) < 1e-6
        inner = on_grid & (col > 0) & (col < int(round(length_m / film.spacing_m)))
        self.nodes = np.flatnonzero(inner)
        self.cols = col[self.nodes]
        order = np.argsort(self.cols, kind="stable")
        self.nodes, self.cols = self.nodes[order], self.cols[order]
        self.starts = np.flatnonzero(np.r_[True, np.diff(self.cols) != 0])
        self.mid = int(np.argmin(np.abs(self.cols[self.starts] - 0.5 * length_m / film.spacing_m)))
        y = film.node_pos_m[:, 1]
        self.width0 = float(y.max() - y.min())

    def ratios(self, pos: np.ndarray) -> np.ndarray:
        if self.nodes.size == 0:
            return np.ones(1)
        y = pos[self.nodes, 1]
        return (np.maximum.reduceat(y, self.starts) - np.minimum.reduceat(y, self.starts)) / self.width0

    def mid_ratio(self, ctx) -> float:
        return float(self.ratios(ctx.node_pos_m)[self.mid])

    def min_ratio(self, ctx) -> float:
        return float(self.ratios(ctx.node_pos_m).min())


def summarize(setup: TensileSetup, result, resolved: dict, reference, out: Path) -> dict:
    """The tensile summary: stiffness (with the static-solve prediction), peak, breaks, widths, and the
    engineering quantities GB/T 13022 reports (nominal area W x D)."""
    cfg, model = setup.config, setup.model
    d = result.column("displacement_m")
    f = result.column("force_N")
    e = result.column("elongation")
    ipk = int(np.argmax(f)) if f.size else 0
    peak = float(f[ipk]) if f.size else 0.0
    k0 = initial_stiffness(d, f, e) if f.size > 3 else float("nan")
    free_edge = strip_stiffness(model.bond_law.stiffness_N_m, cfg.spacing_m, cfg.width_m, cfg.length_m, cfg.topology, model.compression)
    static = model_pull_stiffness(model, "fixed", "moving")["stiffness_N_per_m"]
    first = result.first_break
    broken = result.column("broken_bonds")
    first_break_elong = float(e[np.argmax(broken > 0)]) if (broken > 0).any() else None
    final_length = final_length_ratio(model, result) if result.separation_elongation is not None else None
    md = np.abs(model.bond_direction_np[:, 0]) > 0.99  # bonds along the pull axis
    rest = result.final_bond_rest_length_m
    residual = float(np.mean(rest[md] / model.bond_initial_length_np[md])) if rest is not None else None
    area = cfg.width_m * cfg.thickness_m  # nominal cross-section [m^2]
    yield_pt = yield_point(e, f / area) if cfg.bond_law == "elastoplastic" and f.size else None
    summary = {
        **common_summary(result, model, peak, resolved, out),
        "initial_stiffness_N_per_m": k0,
        "predicted_initial_stiffness_N_per_m": {
            "static_solve_clamped": static,
            "free_edge_formula": free_edge,
            "target_E_D_W_over_L": cfg.youngs_modulus_Pa * cfg.thickness_m * cfg.width_m / cfg.length_m,
        },
        "initial_stiffness_vs_static_solve": (k0 / static - 1.0) if static else None,
        "peak_force_N": peak,
        "displacement_at_peak_m": float(d[ipk]) if d.size else 0.0,
        "elongation_at_peak": float(e[ipk]) if e.size else 0.0,
        "elongation_at_first_break": first_break_elong,
        "elongation_at_separation": result.separation_elongation,
        "first_break_position": first,  # along / across: 0..1 from the fixed clamp / the y = 0 edge
        "min_width_ratio_at_peak": float(result.column("min_width_ratio")[ipk]) if f.size else None,
        "mid_width_ratio_at_peak": float(result.column("mid_width_ratio")[ipk]) if f.size else None,
        "final_length_ratio": final_length,
        "residual_stretch_ratio": residual,
        # GB/T 13022 quantities of the virtual specimen (nominal area W x D); the bond strength input is per bond.
        "tensile_strength_MPa": peak / area / 1e6,
        "elongation_at_break_percent": None if result.separation_elongation is None else 100.0 * result.separation_elongation,
        "modulus_MPa": k0 * cfg.length_m / area / 1e6 if np.isfinite(k0) else None,
        "yield_stress_MPa": None if yield_pt is None else yield_pt[1] / 1e6,
        "yield_elongation": None if yield_pt is None else yield_pt[0],
        "bond_strength_input_MPa": cfg.bond_strength_Pa / 1e6,
    }
    if reference is not None:
        summary["reference"] = compare_reference(reference, d, f, cfg.length_m, result.separation_elongation)
    return summary


def yield_point(elongation: np.ndarray, stress_Pa: np.ndarray, offset: float = 0.002):
    """(elongation, stress [Pa]) where the curve leaves its initial slope by the 0.2 % offset rule, or None."""
    from ..protocol import STIFFNESS_WINDOW

    sel = (elongation >= STIFFNESS_WINDOW[0]) & (elongation <= STIFFNESS_WINDOW[1])
    if sel.sum() < 3:
        return None
    slope = np.polyfit(elongation[sel], stress_Pa[sel], 1)[0]
    below = np.flatnonzero((elongation > STIFFNESS_WINDOW[1]) & (stress_Pa < slope * (elongation - offset)))
    if below.size == 0:
        return None
    i = int(below[0])
    return float(elongation[i]), float(stress_Pa[i])


def final_length_ratio(model, result) -> float | None:
    """Length along x of the broken strip's pieces (sum over pieces of >= 5% of the nodes) / initial length.

    Tension-only pieces that spring back crumple (nothing resists compression), so this is
    well below 1 for the paper's law. ``residual_stretch_ratio`` in the summary is the
    material measure: mean rest length / initial length of the bonds along x (1 for the
    elastic laws, > 1 after plastic flow), the length a piece has when laid flat.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if not result.frames:
        return None
    last = result.frames[-1]
    bonds = model.film.bond_nodes[last.bond_intact]
    n = model.node_count
    _, labels = connected_components(coo_matrix((np.ones(len(bonds)), (bonds[:, 0], bonds[:, 1])), shape=(n, n)), directed=False)
    x = last.node_pos_m[:, 0].astype(np.float64)
    total = 0.0
    for lab in np.unique(labels):
        nodes = labels == lab
        if nodes.sum() >= 0.05 * n:
            total += float(x[nodes].max() - x[nodes].min())
    return total / setup_length(model)


def setup_length(model) -> float:
    lo, hi = model.film.bounds_m
    return float(hi[0] - lo[0])


def write_pictures(setup: TensileSetup, result, summary: dict, out: Path, reference=None) -> None:
    d, f = result.column("displacement_m"), result.column("force_N")
    if not f.size:
        return
    cfg = setup.config
    ann = [(f"peak {summary['peak_force_N']:.3g} N", summary["displacement_at_peak_m"], summary["peak_force_N"])]
    if summary["elongation_at_separation"] is not None:
        xs = summary["elongation_at_separation"] * setup.config.length_m
        ann.append((f"separation at {100 * summary['elongation_at_separation']:.0f}%", xs, float(np.interp(xs, d, f))))
    ref = None if reference is None else (reference.displacement_m, reference.force_N)
    law = summary["bond_law"]
    title = f"virtual tensile test: {law['name']} bonds, {'with' if law['compression'] else 'no'} compression"
    stress_axis = (1.0 / cfg.length_m, 1e-6 / (cfg.width_m * cfg.thickness_m))  # strain per m, MPa per N
    plot_curve(out / "curve.png", d, f, title, ann, ref, stress_axis=stress_axis)
    sep = summary["elongation_at_separation"]
    if result.frames:
        intact = [f for f in result.frames if f.bond_intact.all()]
        broke = len(intact) < len(result.frames)
        before = intact[-1].elongation if intact else result.frames[0].elongation  # last kept frame before the first break
        last = result.frames[-1].elongation
        if broke:
            targets = [0.0, 0.5 * before, before, last]
            labels = ["0%", f"{100 * 0.5 * before:.0f}% (half way to the first break)", f"{100 * before:.0f}% (just before the first break)",
                      f"{100 * last:.0f}% " + ("(after separation)" if sep is not None else "(end, broken bonds)")]  # fmt: skip
        else:
            targets = [0.0, 0.33 * last, 0.66 * last, last]
            labels = ["0%", f"{100 * 0.33 * last:.0f}%", f"{100 * 0.66 * last:.0f}%", f"{100 * last:.0f}% (end, no bond broke)"]
        first = summary.get("first_break_position")
        plot_morphology(out / "morphology.png", setup.film, pick_frames(result.frames, targets, labels), title, view=(0, 1),
                        bond_load_per_strain=setup.model.bond_load_per_strain_np,
                        first_break_bond=None if first is None else first.get("bond"))  # fmt: skip
    plot_width(out / "width.png", result)


def plot_width(path: Path, result) -> None:
    from ..outputs import _pyplot, _save

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    e = result.column("elongation")
    mid, low = result.column("mid_width_ratio").copy(), result.column("min_width_ratio").copy()
    if result.separation_elongation is not None:  # the pieces after separation have no width
        after = e > result.separation_elongation
        mid[after] = np.nan
        low[after] = np.nan
    ax.plot(100 * e, mid, label="mid-length width")
    ax.plot(100 * e, low, label="narrowest width")
    ax.set_xlabel("elongation [%]")
    ax.set_ylabel("width / initial width")
    ax.set_title("lateral shrinkage", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def format_summary(summary: dict) -> str:
    """A few lines for the terminal."""
    def pct(v):
        return "-" if v is None else f"{100 * v:.1f}%"

    fb = summary.get("first_break_position")
    lines = [
        f"status: {summary['status']} ({summary['message']})",
        f"initial stiffness {summary['initial_stiffness_N_per_m']:.4g} N/m "
        f"(static solve of this lattice: {_fmt(summary['predicted_initial_stiffness_N_per_m']['static_solve_clamped'])} N/m)",
        f"peak force {summary['peak_force_N']:.4g} N at {1e3 * summary['displacement_at_peak_m']:.3g} mm",
        f"elongation at first break {pct(summary['elongation_at_first_break'])}, at separation {pct(summary['elongation_at_separation'])}",
        "first break at " + ("-" if fb is None else f"{fb['along']:.2f} along (0 = fixed clamp), {fb['across']:.2f} across"),
        f"narrowest width at peak: {_fmt(summary['min_width_ratio_at_peak'])} of initial",
        f"nominal tensile strength {_fmt(summary.get('tensile_strength_MPa'))} MPa (W x D), modulus {_fmt(summary.get('modulus_MPa'))} MPa"
        + ("" if summary.get("yield_stress_MPa") is None else f", yield {_fmt(summary['yield_stress_MPa'])} MPa"),
        f"{summary['steps']} steps in {summary['wall_time_s']:.1f} s = {_fmt(summary['steps_per_second'])} steps/s on {summary['device']}",
        f"quasi-static: {summary['quasi_static']['quasi_static']} "
        f"(KE/EE mean {_fmt(summary['quasi_static'].get('kinetic_to_elastic_mean'))}, "
        f"clamp force mismatch mean {_fmt(summary['quasi_static'].get('clamp_force_mismatch_mean'))})",
    ]
    return "\n".join(lines)


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


PROTOCOL = register(
    Protocol(
        name="tensile",
        title="tensile (GB/T 13022-1991, paper section 6.1)",
        help="the paper's virtual tensile test (GB/T 13022)",
        config_cls=TensileConfig,
        build=build,
        summarize=summarize,
        write_pictures=write_pictures,
        format_summary=format_summary,
        headline=("elongation_at_separation", "peak_force_N", "initial_stiffness_N_per_m", "tensile_strength_MPa"),
    )
)
run = PROTOCOL.run

__all__ = ["PROTOCOL", "TensileConfig", "TensileSetup", "build", "format_summary", "run"]
