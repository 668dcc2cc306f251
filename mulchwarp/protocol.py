"""Shared machinery of the virtual test protocols: the step schedule, its observers, the run folder.

A protocol (:mod:`mulchwarp.protocols`) builds a :class:`ProtocolSpec`: a model, the
clamp that pulls and the clamp that anchors (with their velocities), a gauge length,
extra per-frame columns and a stop rule. :func:`run_protocol` is the step schedule:

* it advances the solver in chunks between output rows (captured graphs),
* measures clamp forces (every force term), kinetic and elastic energy every row,
* hands every row to the observers (:mod:`mulchwarp.observers`): ``curve.csv``, the kept
  frames, the USD time samples, progress,
* stops when the stop rule says so (default: no intact bond path between the clamps)
  plus a short tail, at a maximum elongation, on divergence (with a message), on Ctrl-C
  or SIGTERM, and returns a :class:`ProtocolResult`.

:func:`run_and_report` turns that into a run folder: ``config.resolved.json`` first,
``curve.csv`` and the USD while running, ``summary.json`` (a first version as soon as
the stepping ends, the full one after post-processing), then the pictures.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from .errors import DivergenceError, InputError
from .jsonio import write_json_atomic
from .model import Control, Model, State
from .observers import CsvObserver, Frame, FrameContext, FrameKeeper, ProgressObserver, UsdObserver, duration_text
from .reference import ReferenceCurve, compare_reference, read_reference  # noqa: F401 - protocols use them from here
from .resume import DEFAULT_EVERY_S as DEFAULT_CHECKPOINT_EVERY_S
from .resume import Resume, RunCheckpointer, RunProgress, blas_cores, check_every_s, cpu_description, package_versions
from .runfolder import LOCK_NAME, SOIL_BASE_NAME, prepare_run_dir, read_curve, unlock  # noqa: F401
from .solver import Solver

log = logging.getLogger(__name__)

BASE_COLUMNS = ("time_s", "displacement_m", "elongation", "force_N", "force_anchor_N", "broken_bonds")
ENERGY_COLUMNS = ("kinetic_energy_J", "elastic_energy_J")
# a soil's columns after its per-body forces; those about the film (SOIL_FILM_COLUMNS) only where there is a film
SOIL_COLUMNS = ("soil_film_force_x_N", "soil_film_force_y_N", "soil_film_force_z_N", "soil_film_normal_force_N", "soil_kinetic_energy_J",
                "soil_max_speed_m_s", "soil_body_overlap_ratio", "soil_film_overlap_ratio", "soil_pair_overlap_ratio",
                "film_stable_mass_node_steps", "film_stable_mass_max_ratio")  # fmt: skip
SOIL_FILM_COLUMNS = ("soil_film_force_x_N", "soil_film_force_y_N", "soil_film_force_z_N", "soil_film_normal_force_N", "soil_film_overlap_ratio",
                     "film_stable_mass_node_steps", "film_stable_mass_max_ratio")  # fmt: skip
STIFFNESS_WINDOW = (0.002, 0.02)  # elongation range of the initial-stiffness fit
WARN_STEPS = 1e8  # more steps than this: a warning before stepping
MAX_STEPS = 1e9  # more steps than this: refused unless force=True
# The wall time announced before stepping (:func:`estimate_wall_s`): nanoseconds per item and step on one core of the
# 2-core x86 VM of round 2 session 21, fitted to the default runs of every protocol (their wall time per step) with
# tools/profile_step.py's shares of the stages; the default runs come out 0.6-1.1 x their measured time
# (docs/architecture.md, "The announced wall time"). The progress lines correct it once they have measured the rate.
NS_PER_NODE_STEP_CPU = 57.0  # a film node's bonds, gravity, integration and share of the rows' measures, per step or film sub-step
NS_PER_NODE_AIR_STEP_CPU = 40.0  # its air drag, per step or film sub-step
NS_PER_NODE_SHAPE_STEP_CPU = 40.0  # its contacts with spheres and planes (a probe, a needle), per step
NS_PER_NODE_MESH_STEP_CPU = 180.0  # ... or, where a tool is a mesh or a box, with them all, per step and (with a
# sharp tool: box edges, a blade) per (1 + Jacobi passes) / 2 of the contacts (BodyContact.iterations); 450 until
# round 2 session 23, when a node stopped testing the walls and floor it is far from and the sharp vertices' pushing
# pass stopped querying the film again (refitted to the pickup and the pull-out)
NS_PER_PARTICLE_STEP_CPU = 500.0  # a free soil particle's pairs and integration, per step (the pairs split over two threads)
NS_PER_PARTICLE_BODY_STEP_CPU = 200.0  # a soil particle's contacts with the tools and walls, per step
NS_PER_PARTICLE_FILM_STEP_CPU = 170.0  # ... and with the film, per step (one film sub-step: every particle looks)
NS_PER_NEAR_PARTICLE_FILM_SUBSTEP_CPU = 760.0  # ... with several, per film sub-step and particle near the film (only they look)


@dataclasses.dataclass
class ProtocolSpec:
    """What a protocol run needs.

    Attributes:
        name: protocol name (for metadata).
        model, solver, control: built objects; the control's clamp velocities are set by run_protocol.
        pull_clamp, anchor_clamp: clamp names; the pull direction is v_pull - v_anchor.
        clamp_velocity_m_s: velocity of each clamp [m/s] (already including any speed-up).
        gauge_length_m: length the elongation refers to [m].
        dt_s: time step [s].
        max_elongation: stop when displacement / gauge length exceeds this.
        frame_count: target number of output frames up to ``max_elongation``.
        usd_every: write every n-th output frame to USD (and keep it for pictures); raised
            automatically so that a run to ``max_elongation`` stays within ``usd_budget_mb``.
        tail_elongation, tail_wave_transits: after the stop rule fires keep running for this much
            more elongation, or this many elastic-wave transits of the gauge length, whichever is
            longer (so the pieces have time to spring back, or not).
        dense_until_elongation, dense_factor: below this elongation write CSV rows
            ``dense_factor`` times more often (for the initial-stiffness fit; not USD frames).
        columns: CSV columns after the base ones, with functions (FrameContext) -> float.
        stop_rule: (FrameContext) -> str | None, a message when the test is over; checked when the
            broken-bond count changes (every row once bonds broke, with ``stop_every_row``; every row
            from the start with ``stop_without_breaks`` too: a heap at rest, a strip slid out).
            Default: the pull and anchor clamps are no longer joined.
        load_body: a body that loads the film instead of the pull clamp (a probe, a tine): the
            displacement is its travel, the force the film's resistance along its motion
            (``body_velocity_m_s`` sets its velocity); the anchor clamp gives the reaction.
        pace_max: adaptive loading (:class:`LoadPacer`): while the film is far from failure the
            clamps and bodies move up to this many times faster than their velocities here
            (1: constant speed).
        approach_pace: while the film carries no load yet (the pull force below ``approach_preload_N`` times
            the current approach factor, and no bond broken) the load moves up to this many times faster, as a
            test machine's crosshead approaches at speed before the preload; once the force reaches it, the
            spec's speed for the rest of the run (1: no approach). ``approach_preload_N`` None: 5 % of the
            weakest bond's breaking force.
        usd_soil_every: write every n-th soil particle to the USD (and so to the VTK export).
        initial_state: the State the run starts from (a prepared scene, e.g. a film buried in a
            settled bed; its clock at 0); default the model's rest state.
        expected_elongation: where the stop rule fires at the latest in a run that goes as the protocol
            expects (the repose: the tube has risen past the settled fill's top, and the heap's settle time
            has passed), in the unit of ``max_elongation``; the announced wall time and the progress count to
            it, a run that goes past it counts on to ``max_elongation``. The rows and the end follow
            ``max_elongation`` alone. None: the run is expected to go to ``max_elongation``.
        end_message: what the run's message (summary.json, results.csv) says when it goes to ``max_elongation``
            without its stop rule firing (status ``max_elongation``), in the protocol's own words (the pickup: the
            tine's pass and hold are done); None: "reached the maximum elongation X", the tensile and tear wording.
        anchor_clamp may be None when the soil holds the film (pull-out): ``force_anchor_N`` is
        then the force of the soil and the bodies on the film, against the pull.
    """

    name: str
    model: Model
    solver: Solver
    control: Control
    pull_clamp: str
    anchor_clamp: str | None
    clamp_velocity_m_s: dict
    gauge_length_m: float
    dt_s: float
    max_elongation: float
    frame_count: int = 1000
    usd_every: int = 5
    usd_budget_mb: float = 100.0
    tail_elongation: float = 0.05
    tail_wave_transits: float = 50.0
    dense_until_elongation: float = 0.03
    dense_factor: int = 10
    columns: dict = dataclasses.field(default_factory=dict)
    stop_rule: object = None
    stop_every_row: bool = False
    stop_without_breaks: bool = False
    load_body: str | None = None
    body_velocity_m_s: dict = dataclasses.field(default_factory=dict)
    pace_max: float = 1.0
    approach_pace: float = 1.0
    approach_preload_N: float | None = None
    initial_state: object = None
    usd_soil_every: int = 1
    expected_elongation: float | None = None
    end_message: str | None = None

    def _anchor_velocity(self) -> np.ndarray:
        return np.zeros(3) if self.anchor_clamp is None else np.asarray(self.clamp_velocity_m_s[self.anchor_clamp], float)

    @property
    def pull_direction(self) -> np.ndarray:
        if self.load_body is not None:
            v = np.asarray(self.body_velocity_m_s[self.load_body], float)
            if not np.linalg.norm(v) > 0.0:
                raise InputError(f"the load body {self.load_body!r} must move (nonzero velocity)")
            return v / np.linalg.norm(v)
        rel = np.asarray(self.clamp_velocity_m_s[self.pull_clamp], float) - self._anchor_velocity()
        n = np.linalg.norm(rel)
        if n <= 0.0:
            raise InputError("the pull and anchor clamps must move relative to each other (nonzero speed)")
        return rel / n

    @property
    def separation_speed_m_s(self) -> float:
        if self.load_body is not None:
            return float(np.linalg.norm(self.body_velocity_m_s[self.load_body]))
        rel = np.asarray(self.clamp_velocity_m_s[self.pull_clamp], float) - self._anchor_velocity()
        return float(np.linalg.norm(rel))


@dataclasses.dataclass
class ProtocolResult:
    """Everything a protocol needs to summarize a run."""

    status: str  # "separated", "max_elongation", "diverged", "interrupted"
    message: str
    columns: tuple
    rows: np.ndarray  # (frames, len(columns))
    frames: list
    steps: int
    wall_s: float
    first_break: dict | None
    separation_elongation: float | None
    final_bond_rest_length_m: np.ndarray | None
    final_state: State | None = None  # the State at the end (None for a run read back from files)
    resumed_at_steps: tuple = ()  # the steps a resumed run went on from its checkpoints (mulchwarp.resume)

    def column(self, name: str) -> np.ndarray:
        return self.rows[:, self.columns.index(name)] if self.rows.size else np.zeros(0)


# -- the step schedule -----------------------------------------------------------------------------


def usd_frames_within(model: Model, budget_mb: float) -> int:
    """How many USD frames fit in ``budget_mb``: per frame float32 points of the mesh, the nodes and
    two per bond (curves), a float strain and an RGB colour per bond."""
    bytes_per_frame = 12 * (2 * model.node_count + 2 * model.bond_count) + 16 * model.bond_count
    if model.soil is not None:
        bytes_per_frame += 12 * model.soil.count
    return max(2, int(budget_mb * 1e6 / bytes_per_frame))


def clamps_connected(model: Model, bond_intact: np.ndarray, a: str, b: str) -> bool:
    """True when an intact-bond path joins clamp ``a`` to clamp ``b``."""
    labels = intact_components(model, bond_intact)
    return bool(np.intersect1d(labels[model.clamp_nodes[a]], labels[model.clamp_nodes[b]]).size)


def intact_components(model: Model, bond_intact: np.ndarray) -> np.ndarray:
    """(N,) label of each node's connected component over intact bonds."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    bonds = model.film.bond_nodes[bond_intact]
    n = model.node_count
    graph = coo_matrix((np.ones(len(bonds), dtype=np.int8), (bonds[:, 0], bonds[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def clamps_separated(ctx: FrameContext) -> str | None:
    """The default stop rule: no intact bond path joins the pull and the anchor clamp (never, without both clamps)."""
    spec = ctx.spec
    if spec.pull_clamp is None or spec.anchor_clamp is None:
        return None
    if clamps_connected(spec.model, ctx.bond_intact, spec.pull_clamp, spec.anchor_clamp):
        return None
    return f"the clamps separated at elongation {ctx.elongation:.4g}"


class LoadPacer:
    """Adaptive loading: how many times faster than the spec's velocities the load moves next.

    Constant speed (factor 1) through the dense rows of the initial-stiffness fit
    (``spec.dense_until_elongation``), and again once a bond has broken or the most loaded
    intact bond carries ``slow_at`` of its breaking force (strain x k L0 / F_break, an upper
    bound of the load for laws that yield or soften) or of its breaking strain. Below ``fast_below`` of it the factor
    is ``spec.pace_max``, linear in between; from one output row to the next it grows by at
    most ``max_change`` (so the film is not hit by a velocity step) and falls at once. While
    the kinetic energy exceeds ``max_kinetic_to_elastic`` of the elastic energy (the loading
    is too fast to be quasi-static already) it only falls. Laws with no finite
    breaking force, and rate-dependent laws (their answer depends on the speed), are not
    paced. The displacement is the integral of the paced speed.
    """

    def __init__(self, spec: ProtocolSpec, fast_below: float = 0.8, slow_at: float = 0.95, max_change: float = 1.2,
                 max_kinetic_to_elastic: float = 3e-4):  # fmt: skip
        self.spec = spec
        self.max_kinetic_to_elastic = max_kinetic_to_elastic
        self.pace_max = float(spec.pace_max)
        self.fast_below, self.slow_at, self.max_change = fast_below, slow_at, max_change
        self.load_per_strain = spec.model.bond_load_per_strain_np
        break_strain = float(getattr(spec.model.bond_law, "break_strain", math.inf) or math.inf)
        if math.isfinite(break_strain) and break_strain > 0.0:  # a law that breaks at a strain: the nearer of the two
            self.load_per_strain = np.maximum(self.load_per_strain, 1.0 / break_strain)
        rate_dependent = spec.model.bond_law.rate_dependent
        self.pacing = self.pace_max > 1.0 and bool(np.any(self.load_per_strain > 0.0)) and not rate_dependent
        # the approach: fast until the film first carries the preload
        self.approach_pace = float(spec.approach_pace)
        preload = spec.approach_preload_N
        if preload is None:
            fmax = spec.model.bond_break_force_np
            fmax = fmax[np.isfinite(fmax) & (fmax > 0.0)]
            preload = 0.05 * float(fmax.min()) if fmax.size else None
        self.approach_preload_N = preload
        self.approaching = self.approach_pace > 1.0 and preload is not None and not rate_dependent
        self.approach_end_m: float | None = None  # displacement where the approach ended
        self.enabled = self.pacing or self.approaching
        self.fastest = max(self.pace_max if self.pacing else 1.0, self.approach_pace if self.approaching else 1.0)
        self.factor = 1.0

    def next_factor(self, elongation: float, broken: int, bond_intact: np.ndarray, kinetic_to_elastic: float = 0.0,
                    pull_force_N: float = 0.0, displacement_m: float = 0.0) -> float:  # fmt: skip
        if not self.enabled:
            return 1.0
        if self.approaching:
            # the film's resistance to a faster crosshead grows in proportion (0.6 mN at the set speed, 5 mN at 8 x on
            # the tear's swinging specimen): the preload scales with the approach factor
            if broken or abs(pull_force_N) >= self.approach_preload_N * max(1.0, self.factor):
                self.approaching = False  # loaded: the approach is over for good, at once
                self.approach_end_m = displacement_m
                self.factor = 1.0
            else:
                self.factor = min(self.approach_pace, self.factor * self.max_change)
                return self.factor
        if not self.pacing:
            self.factor = 1.0
            return 1.0
        target = 1.0
        if elongation >= self.spec.dense_until_elongation and broken == 0:
            strain = self.spec.solver.last_bond_strain()
            ratio = float(np.max(np.where(bond_intact, strain * self.load_per_strain, 0.0), initial=0.0))
            x = min(1.0, max(0.0, (self.slow_at - ratio) / (self.slow_at - self.fast_below)))
            target = 1.0 + (self.pace_max - 1.0) * x
            if kinetic_to_elastic > self.max_kinetic_to_elastic:  # inertia shows: no faster, a step slower
                target = min(target, max(1.0, self.factor / self.max_change))
        self.factor = min(target, self.factor * self.max_change)  # faster gradually, slower at once
        if broken:
            self.factor = 1.0  # failure under way: the standard speed at once
        return self.factor


def _steps_to(spec: ProtocolSpec, elongation: float) -> int:
    """Steps to ``elongation`` (at least 1) at the spec's speed and time step."""
    total_time = elongation * spec.gauge_length_m / spec.separation_speed_m_s
    return max(1, int(math.ceil(total_time / spec.dt_s)))


def planned_steps(spec: ProtocolSpec) -> int:
    """Steps to the maximum elongation at the spec's time step."""
    return _steps_to(spec, spec.max_elongation)


def expected_steps(spec: ProtocolSpec) -> int:
    """Steps to where the run is expected to end at the latest (``spec.expected_elongation``), at most the planned steps."""
    planned = planned_steps(spec)
    if spec.expected_elongation is None:
        return planned
    return min(planned, _steps_to(spec, spec.expected_elongation))


def estimate_wall_s(spec: ProtocolSpec, steps: int) -> float | None:
    """Seconds that ``steps`` steps of ``spec`` take on a CPU, from what one step holds (the NS_PER_* costs): the film's
    nodes in each of its sub-steps (their air drag where the solver has it), the nodes' and the particles' contacts
    with the tools, the free particles' pairs (on two threads where the solver splits them) and the particles'
    contacts with the film in each sub-step. None off a CPU (no costs measured there)."""
    m, solver = spec.model, spec.solver
    if not m.device.is_cpu:
        return None
    from .bodies import BOX, MESH

    nodes = m.node_count
    particles = m.soil.count if m.soil is not None else 0
    threads = 2 if solver.threads == 2 else 1
    substeps = solver.effective_film_substeps()
    air = any(t.name == "air_drag" for t in solver.force_terms)
    bodies = m.bodies.bodies if m.bodies is not None else ()
    meshes = any(b.shape.kind in (MESH, BOX) for b in bodies)
    film_ns = nodes * (NS_PER_NODE_STEP_CPU + (NS_PER_NODE_AIR_STEP_CPU if air else 0.0)) * substeps  # its sub-steps
    passes = max((c.iterations for c in solver.constraints if c.name == "contact"), default=1)  # sharp tools take more
    node_tools_ns = nodes * (NS_PER_NODE_MESH_STEP_CPU * 0.5 * (1 + passes) if meshes else NS_PER_NODE_SHAPE_STEP_CPU if bodies else 0.0)
    if not particles:
        return steps * (film_ns / threads + node_tools_ns) * 1e-9  # a film alone is split in two halves (partition.TwoPartStepper)
    pairs_ns = m.soil.free_count * NS_PER_PARTICLE_STEP_CPU  # fixed particles evaluate no pairs
    particle_tools_ns = particles * (NS_PER_PARTICLE_BODY_STEP_CPU if bodies else 0.0)
    if nodes and substeps == 1:
        film_ns += particles * NS_PER_PARTICLE_FILM_STEP_CPU
    elif nodes:  # the film's sub-steps visit only the particles listed near it (mulchwarp.soil.SoilForces)
        film_ns += _particles_near_film(spec) * NS_PER_NEAR_PARTICLE_FILM_SUBSTEP_CPU * substeps
    if threads == 2 and nodes and substeps > 1:  # the film and its tools on one thread, the particles on the other
        ns = max(film_ns + node_tools_ns, pairs_ns + particle_tools_ns)
    else:  # two threads split the pairs; the rest is on one
        ns = pairs_ns / threads + film_ns + node_tools_ns + particle_tools_ns
    return steps * ns * 1e-9


def _particles_near_film(spec: ProtocolSpec) -> int:
    """The particles of the initial state within their radius, the node radius and the largest skin (the smallest
    radius) of a film node: about those the soil's lists give film candidates."""
    from scipy.spatial import cKDTree

    m, state = spec.model, spec.initial_state
    gap, _ = cKDTree(state.node_pos.numpy()).query(state.soil_pos.numpy())
    return int(np.count_nonzero(gap <= m.soil.radius_np + m.node_radius_m + m.soil.r_min_m))


def check_run_size(spec: ProtocolSpec, force: bool = False) -> dict:
    """Steps and an estimated wall time of the run; InputError above MAX_STEPS unless ``force``, a warning above WARN_STEPS.

    ``estimated_wall_s``: seconds (:func:`estimate_wall_s`), (shortest, longest) for a paced run (:class:`LoadPacer`:
    it may take down to 1 / its fastest pace of the steps), None off a CPU; for the run to ``expected_steps`` where the
    protocol expects it to stop sooner (``ProtocolSpec.expected_elongation``)."""
    steps = planned_steps(spec)
    expected = expected_steps(spec)
    particles = spec.model.soil.count if spec.model.soil is not None else 0
    longest = estimate_wall_s(spec, expected)
    pacer = LoadPacer(spec)
    fastest = pacer.fastest if pacer.enabled else 1.0  # a paced run may take down to 1 / fastest of the steps
    est = None if longest is None else (longest / fastest, longest) if fastest > 1.0 else longest
    nodes = spec.model.node_count
    what = " and ".join([f"{nodes:,} nodes"] * bool(nodes or not particles) + [f"{particles:,} soil particles"] * bool(particles))
    text = f"{steps:,} steps of {spec.dt_s:.3g} s on {what} if it runs to its end"
    if expected < steps:
        text += f"; expected to stop by step {expected:,}"
    if fastest > 1.0:
        text += f", fewer while the load is paced (up to {fastest:g} x faster)"
        if longest is not None:
            text += f": about {duration_text(longest / fastest)} to {duration_text(longest)} on this CPU"
    elif longest is not None:
        text += f", {'in ' if expected < steps else ''}about {duration_text(longest)} on this CPU"
    if steps > MAX_STEPS and not force:
        raise InputError(f"{text}: more than {MAX_STEPS:.0e} steps; raise --speedup or --mass-scale, shorten the test, "
                         "or pass --force to run it anyway")  # fmt: skip
    if steps > WARN_STEPS:
        log.warning("%s: a long run (more than %.0e steps)", text, WARN_STEPS)
    return {"planned_steps": steps, "expected_steps": expected, "estimated_wall_s": est, "text": text}


def drive(spec: ProtocolSpec, factor: float = 1.0) -> float:
    """Set the spec's clamp and body velocities (times ``factor``) on its Control and return its time step, checked for them."""
    for name, v in spec.clamp_velocity_m_s.items():
        spec.control.set_clamp_velocity(name, tuple(factor * np.asarray(v, dtype=float)))
    for name, v in spec.body_velocity_m_s.items():
        spec.control.set_body_motion(name, velocity_m_s=tuple(factor * np.asarray(v, dtype=float)))
    return spec.solver.check_step(spec.control, spec.dt_s)


def run_protocol(spec: ProtocolSpec, out_dir, usd_path=None, usd_metadata=None, progress: bool | None = None,
                 usd_display_width_m: float | None = None, estimated_wall_s: float | tuple | None = None,
                 checkpointer: RunCheckpointer | None = None, resume: Resume | None = None) -> ProtocolResult:  # fmt: skip
    """Run ``spec`` and write ``curve.csv`` (and the USD file if ``usd_path``) into ``out_dir``.

    ``progress``: None (a bar on a terminal, lines elsewhere), True (the bar), False (nothing).
    ``estimated_wall_s``: the wall time announced before the run; the progress says so when the measured rate is far off.
    ``checkpointer``: writes the run's checkpoint between two chunks, every so often (:mod:`mulchwarp.resume`).
    ``resume``: go on from such a checkpoint (:func:`mulchwarp.resume.read_resume`) as the run that never stopped.
    """
    from .usd import UsdRunWriter

    model, solver, control = spec.model, spec.solver, spec.control
    state = spec.initial_state if spec.initial_state is not None else model.state()
    pacer = LoadPacer(spec)
    if pacer.enabled:
        drive(spec, pacer.fastest)  # the fastest loading must be steppable too
    dt = drive(spec)
    resumed_at_steps = ()
    if resume is not None:
        state = resume.state
        resumed_at_steps = (*resume.resumed_at_steps, state.step_count)  # the steps where this run went on (each session's start)
    direction = spec.pull_direction
    speed = spec.separation_speed_m_s
    wave_speed = model.material.wave_speed_m_s / math.sqrt(model.mass_scale)
    tail_time_s = max(spec.tail_elongation * spec.gauge_length_m / speed, spec.tail_wave_transits * spec.gauge_length_m / wave_speed)
    total_steps = planned_steps(spec)
    steps_per_frame = max(1, int(round(total_steps / max(1, spec.frame_count))))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # per body the film's force and torque on it and its film contacts (a film's columns: the film's largest penetration
    # of the bodies, the layers' overlap, the film-soil force and overlap, the film's stable-mass counts, energies and
    # load pace); with a soil, per body the soil's force, and the soil's energy, speed and largest overlaps / radius
    film = model.node_count > 0  # a model without a film (the repose test's) writes none of the film's columns
    self_contact = any(c.name == "self_contact" for c in solver.constraints)
    columns = [*BASE_COLUMNS, *spec.columns.keys()]
    if film:
        columns += [f"{b}_{q}" for b in model.body_names for q in ("force_x_N", "force_y_N", "force_z_N", "torque_x_N_m",
                                                                   "torque_y_N_m", "torque_z_N_m", "contacts")]  # fmt: skip
        if model.bodies is not None:
            columns.append("max_penetration_m")
        if self_contact:
            columns.append("self_overlap_m")  # largest overlap of the film's layers (thickness - distance)
    if model.soil is not None:
        columns += [f"{b}_soil_force_{a}_N" for b in model.body_names for a in "xyz"]
        columns += [c for c in SOIL_COLUMNS if film or c not in SOIL_FILM_COLUMNS]
    if film:
        columns += [*ENERGY_COLUMNS, "load_pace"]
    usd_every = max(1, int(spec.usd_every), int(math.ceil(max(1, spec.frame_count) / usd_frames_within(model, spec.usd_budget_mb))))
    frame_time_s = steps_per_frame * dt * usd_every
    stop_rule = spec.stop_rule or clamps_separated

    keeper = FrameKeeper(solver, usd_every)
    csv = CsvObserver(out_dir / "curve.csv", columns, resume_bytes=None if resume is None else resume.csv_bytes)
    observers: list = [csv, keeper]
    usd = None
    if usd_path is not None:
        usd = UsdObserver(UsdRunWriter(usd_path, model, 1.0 / frame_time_s, usd_metadata, display_width_m=usd_display_width_m,
                                       soil_every=spec.usd_soil_every), keeper, spec)  # fmt: skip
        observers.append(usd)

    rows: list = []
    # lp.clock, the loading clock: steps at the spec's speed (= the step count at constant speed); paced runs take fewer steps
    lp = RunProgress("max_elongation", spec.end_message or f"reached the maximum elongation {spec.max_elongation:g}")
    wall_before = 0.0
    if resume is not None:  # go on as the run that never stopped: its schedule, pacer, stop rule, frames and rows
        lp, rows, wall_before = dataclasses.replace(resume.progress), list(resume.rows), resume.wall_s
        resume.restore(spec, pacer, keeper)
        if usd is not None:
            for f in keeper.frames:
                usd.write(f)
    bar = None
    if progress is not False:
        bar = ProgressObserver(spec.name, expected_steps(spec), terminal=sys.stderr.isatty() if progress is None else True,
                               estimate_s=estimated_wall_s if resume is None else None, start_step=state.step_count,
                               paced=pacer.enabled, start_clock=lp.clock, longest_steps=total_steps)  # fmt: skip
        if lp.stop_at_step is not None:
            bar.set_total(lp.stop_at_step)
        observers.append(bar)
    t_wall = time.perf_counter()
    chunks = 0
    try:
        while True:
            if checkpointer is not None and chunks and checkpointer.due():  # between two chunks: a resumable point
                checkpointer.save(state, control, lp, pacer, spec.stop_rule, keeper, csv, rows, wall_before + time.perf_counter() - t_wall,
                                  resumed_at_steps)  # fmt: skip
            meas = solver.measure(state, control, dt_s=dt)
            pos_np = state.node_pos.numpy()
            broken_step = state.bond_broken_step.numpy()
            intact_np = broken_step < 0
            nbroken = int((~intact_np).sum())
            if pacer.enabled:
                lp.disp += speed * pacer.factor * (meas.time_s - lp.t_prev)
                lp.t_prev = meas.time_s
            else:
                lp.disp = speed * meas.time_s
            elong = lp.disp / spec.gauge_length_m
            ctx = FrameContext(spec, state, meas, pos_np, intact_np, elongation=elong, clock=lp.clock)
            if spec.load_body is not None:  # the film (and the soil) resist the body; the anchor clamp holds the film
                resist = np.asarray(meas.body_force_N[spec.load_body])
                if meas.soil is not None:
                    resist = resist + meas.soil["body_force_N"][spec.load_body]
                force = float(-np.dot(resist, direction))
                anchor_force = float(-np.dot(meas.clamp_force_N[spec.anchor_clamp], direction)) if spec.anchor_clamp is not None else 0.0
            else:
                force = float(np.dot(meas.clamp_force_N[spec.pull_clamp], direction))
                if spec.anchor_clamp is not None:
                    anchor_force = float(-np.dot(meas.clamp_force_N[spec.anchor_clamp], direction))
                else:  # the soil holds the film (and any body it rubs on): their force on the film, against the pull
                    hold = np.asarray(meas.soil["film_force_N"]) if meas.soil is not None else np.zeros(3)
                    for b in model.body_names:
                        hold = hold - meas.body_force_N[b]
                    anchor_force = float(-np.dot(hold, direction))
            values = dict(zip(BASE_COLUMNS, (meas.time_s, lp.disp, elong, force, anchor_force, nbroken)))
            values.update((name, float(fn(ctx))) for name, fn in spec.columns.items())
            for b in model.body_names:
                values.update(zip((f"{b}_force_x_N", f"{b}_force_y_N", f"{b}_force_z_N"), meas.body_force_N[b].tolist()))
                values.update(zip((f"{b}_torque_x_N_m", f"{b}_torque_y_N_m", f"{b}_torque_z_N_m"), meas.body_torque_N_m[b].tolist()))
                values[f"{b}_contacts"] = meas.body_contacts[b]
            if model.bodies is not None:
                values["max_penetration_m"] = meas.max_penetration_m
            if self_contact:
                values["self_overlap_m"] = meas.self_overlap_m
            if meas.soil is not None:
                so = meas.soil
                for b in model.body_names:
                    values.update(zip((f"{b}_soil_force_x_N", f"{b}_soil_force_y_N", f"{b}_soil_force_z_N"), so["body_force_N"][b].tolist()))
                values.update(zip(("soil_film_force_x_N", "soil_film_force_y_N", "soil_film_force_z_N"), np.asarray(so["film_force_N"]).tolist()))
                values.update(soil_film_normal_force_N=so["film_normal_force_N"], soil_kinetic_energy_J=so["kinetic_energy_J"],
                              soil_max_speed_m_s=so["max_speed_m_s"], soil_body_overlap_ratio=so["max_body_overlap_ratio"],
                              soil_film_overlap_ratio=so["max_film_overlap_ratio"], soil_pair_overlap_ratio=so["max_pair_overlap_ratio"],
                              film_stable_mass_node_steps=so["stable_mass_node_steps"], film_stable_mass_max_ratio=so["stable_mass_max_ratio"])  # fmt: skip
            values.update(kinetic_energy_J=meas.kinetic_energy_J, elastic_energy_J=meas.elastic_energy_J, load_pace=pacer.factor)
            ctx.row = [values[c] for c in columns]
            rows.append(ctx.row)
            lp.peak_force = max(lp.peak_force, force)
            ctx.peak_force_N = lp.peak_force
            if nbroken and lp.first_break is None:
                lp.first_break = _first_break(model, state, broken_step, dt)
            if (nbroken != lp.broken_prev or (spec.stop_every_row and (nbroken or spec.stop_without_breaks))) and lp.stop_at_step is None:
                reason = stop_rule(ctx)
                if reason:
                    lp.separation_elongation = elong
                    lp.stop_at_step = meas.step + int(math.ceil(tail_time_s / dt))
                    lp.status, lp.message = "separated", reason
                    if bar is not None:
                        bar.set_total(lp.stop_at_step)
            lp.broken_prev = nbroken
            ctx.stopping = (lp.stop_at_step is not None and meas.step >= lp.stop_at_step) or lp.clock >= total_steps
            on_frame = lp.clock >= lp.next_regular_step
            ctx.regular = on_frame or ctx.stopping
            # USD time codes follow the loading clock (time at the spec's speed): regular frames on whole codes, the last
            # row (at max_elongation) and a stop's tail rows at their clock's exact code
            ctx.time_code = lp.regular_rows / usd_every if on_frame else lp.clock / (steps_per_frame * usd_every)
            for obs in observers:
                obs.on_row(ctx)
            if ctx.regular:
                lp.next_regular_step += steps_per_frame
                lp.regular_rows += 1
            if ctx.stopping:
                break
            previous = pacer.factor
            factor = pacer.next_factor(elong, nbroken, intact_np, meas.kinetic_energy_J / max(meas.elastic_energy_J, 1e-300),
                                       pull_force_N=force, displacement_m=lp.disp)  # fmt: skip
            if factor != previous:
                drive(spec, factor)
            # to the next row, and the last chunk to max_elongation (total_steps on the loading clock), not past it
            n = min(lp.next_regular_step, total_steps) - lp.clock
            if elong < spec.dense_until_elongation:  # finer CSV rows for the initial stiffness fit
                n = min(n, max(1, steps_per_frame // spec.dense_factor))
            n = max(1, int(math.ceil(n / factor - 1e-9)))
            if lp.stop_at_step is not None:
                n = min(n, max(1, lp.stop_at_step - meas.step))
            solver.advance(state, control, dt, n)
            chunks += 1
            lp.clock += n * factor
    except DivergenceError as exc:
        lp.status, lp.message = "diverged", str(exc)
        log.error("%s", exc)
    except KeyboardInterrupt:
        lp.status, lp.message = "interrupted", "stopped by the user (Ctrl-C or SIGTERM); outputs hold the frames so far"
        if checkpointer is not None and checkpointer.path.exists():
            lp.message += f"; `mulchwarp resume {out_dir}` goes on from its last checkpoint"
        log.warning("%s", lp.message)
    finally:
        for obs in observers:
            obs.close()
    wall = wall_before + time.perf_counter() - t_wall
    return ProtocolResult(
        status=lp.status,
        message=lp.message,
        columns=tuple(columns),
        rows=np.asarray(rows, dtype=np.float64),
        frames=keeper.frames,
        steps=state.step_count,
        wall_s=wall,
        first_break=lp.first_break,
        separation_elongation=lp.separation_elongation,
        final_bond_rest_length_m=getattr(state, "bond_rest_length", model.bond_initial_length).numpy(),
        final_state=state,
        resumed_at_steps=resumed_at_steps,
    )


def _first_break(model: Model, state: State, broken_step: np.ndarray, dt: float) -> dict:
    """Where and when the first bond broke: rest midpoint normalized by the film's bounding box."""
    broken = np.flatnonzero(broken_step >= 0)
    first_step = broken_step[broken].min()
    candidates = broken[broken_step[broken] == first_step]
    force = state.bond_failure_force.numpy()
    b = int(candidates[np.argmax(force[candidates])])
    film = model.film
    mid = film.node_pos_m[film.bond_nodes[b]].mean(axis=0)
    lo, hi = film.bounds_m
    span = np.where(hi - lo > 0, hi - lo, 1.0)
    rel = (mid - lo) / span
    return {
        "bond": b,
        "step": int(first_step),
        "time_s": float(first_step * dt),
        "failure_force_N": float(force[b]),
        "rest_midpoint_m": mid.tolist(),
        "along": float(rel[0]),
        "across": float(rel[1]),
        "bonds_broken_that_step": int(candidates.size),
    }


def quasi_static_indicators(result: ProtocolResult, peak_force_N: float, warn_kinetic_ratio=0.05, warn_force_mismatch=0.05) -> dict:
    """Kinetic / elastic energy and clamp-force mismatch over the loaded part of the run (before the first break)."""
    ke = result.column("kinetic_energy_J")
    ee = result.column("elastic_energy_J")
    f = result.column("force_N")
    broken = result.column("broken_bonds")
    loaded = (ee > 0.01 * ee.max()) & (broken == 0) if ee.size and ee.max() > 0 else np.zeros(ke.shape, bool)
    out = {"frames_used": int(loaded.sum())}
    if loaded.any():
        ratio = ke[loaded] / ee[loaded]
        out["kinetic_to_elastic_max"] = float(ratio.max())
        out["kinetic_to_elastic_mean"] = float(ratio.mean())
        ff = result.column("force_anchor_N")
        mismatch = np.abs(f[loaded] - ff[loaded]) / max(abs(peak_force_N), 1e-300)
        out["clamp_force_mismatch_max"] = float(mismatch.max())
        out["clamp_force_mismatch_mean"] = float(mismatch.mean())
    # The small-strain window of the initial-stiffness fit, where a too fast start shows first.
    el = result.column("elongation")
    window = (el >= STIFFNESS_WINDOW[0]) & (el <= STIFFNESS_WINDOW[1]) & (broken == 0)
    if window.any() and np.abs(f[window]).max() < 0.01 * max(abs(peak_force_N), 1e-300):
        window[:] = False  # no load yet in that window (a membrane under a probe: F ~ d^3): nothing to check there
    if window.any():
        ff = result.column("force_anchor_N")
        scale = max(float(np.mean(np.abs(f[window]))), 1e-300)
        out["initial_window_clamp_force_mismatch"] = float(np.mean(np.abs(f[window] - ff[window])) / scale)
        out["initial_window_kinetic_to_elastic_max"] = float(np.max(ke[window] / np.maximum(ee[window], 1e-300)))
    warnings = []
    if out.get("initial_window_clamp_force_mismatch", 0.0) > 0.1:
        warnings.append(
            f"not quasi-static at small strain: the clamp forces differ by {100 * out['initial_window_clamp_force_mismatch']:.3g}% "
            "over the initial-stiffness window; lower the speed-up (the initial stiffness is unreliable)"
        )
    if out.get("kinetic_to_elastic_mean", 0.0) > warn_kinetic_ratio:
        warnings.append(
            f"not quasi-static: mean kinetic/elastic energy {out['kinetic_to_elastic_mean']:.3g} > {warn_kinetic_ratio}; lower the speed-up"
        )
    if out.get("clamp_force_mismatch_mean", 0.0) > warn_force_mismatch:
        warnings.append(
            f"not quasi-static: the clamp forces differ by {100 * out['clamp_force_mismatch_mean']:.3g}% of the peak on average; lower the speed-up"
        )
    out["quasi_static"] = not warnings
    out["warnings"] = warnings
    return out


def initial_stiffness(displacement_m: np.ndarray, force_N: np.ndarray, elongation: np.ndarray, lo=None, hi=None) -> float:
    """Least-squares slope dF/dl [N/m] over the small-strain window lo <= elongation <= hi (default 0.2-2 %)."""
    lo = STIFFNESS_WINDOW[0] if lo is None else lo
    hi = STIFFNESS_WINDOW[1] if hi is None else hi
    sel = (elongation >= lo) & (elongation <= hi)
    if sel.sum() < 3:
        sel = np.argsort(np.abs(elongation - hi))[:3]
    x, y = displacement_m[sel], force_N[sel]
    A = np.stack([x, np.ones_like(x)], axis=1)
    slope, _ = np.linalg.lstsq(A, y, rcond=None)[0]
    return float(slope)




def common_summary(result: ProtocolResult, model: Model, peak_force_N: float, resolved: dict, out: Path, warn: bool = True) -> dict:
    """Summary fields every protocol reports: status, bond law, speed, device, quasi-static indicators, inputs. A model
    without a film (the repose test's) has none of the film's: its bond law, node-steps and quasi-static indicators
    are None (they would describe an empty lattice: a clamp-force check of clamps that hold nothing)."""
    import platform

    film = model.node_count > 0
    qs = quasi_static_indicators(result, peak_force_N) if film else None
    for w in qs["warnings"] if warn and film else ():
        log.warning("%s", w)
    diag = model.bond_law.diagnostics(model, resolved.get("dt_s", 0.0)) if film else {}  # its warnings were logged before the run
    if warn and diag.get("dashpot_saturation", 0.0) > 0.1:
        log.warning("the dashpot is too stiff for the step (c dt w = %.3g): its force saturates below c ds/dt; "
                    "raise --mass-scale to resolve it", diag["dashpot_saturation"])  # fmt: skip
    out = {
        "status": result.status,
        "message": result.message,
        "bond_law": {**model.bond_law.parameters(), "compression": model.compression, **diag} if film else None,
        "steps": result.steps,
        "wall_time_s": result.wall_s,
        "steps_per_second": result.steps / result.wall_s if result.wall_s > 0 else None,
        "node_steps_per_second": result.steps * model.node_count / result.wall_s if result.wall_s > 0 and film else None,
        "device": str(model.device),
        "machine": f"{platform.machine()} {platform.processor() or ''} ({os.cpu_count()} cores)".strip(),
        "cpu": cpu_description(),  # Warp compiles its CPU kernels for this CPU: a run's bits follow it (docs/pickup.md)
        "blas": blas_cores(),  # host-side linear algebra follows them in its last bits (docs/soil.md, "OpenBLAS's kernels")
        "versions": package_versions(),
        "quasi_static": qs,
        "inputs": resolved,
        "run_folder": str(out),
    }
    if result.resumed_at_steps:  # wall_time_s sums the sessions (the stepping of each; not the rebuilds between)
        out["resumed_at_steps"] = [int(k) for k in result.resumed_at_steps]
    if film and "film_stable_mass_node_steps" in result.columns and result.rows.size:
        # film nodes the soil pressed past the step's bound took a stable mass (kernels.node_integrate): how often, how much
        steps = result.column("film_stable_mass_node_steps")
        out["film_stable_mass"] = {"node_steps": int(steps.sum()), "node_steps_fraction": float(steps.sum() / max(result.steps * model.node_count, 1)),
                                   "max_ratio": float(result.column("film_stable_mass_max_ratio").max())}  # fmt: skip
    return out


@dataclasses.dataclass
class ProtocolSetup:
    """Everything a protocol's ``build`` makes: config, film, model, solver, control, spec."""

    config: object
    film: object
    model: Model
    solver: Solver
    control: Control
    spec: ProtocolSpec


def resolved_inputs(protocol, setup: ProtocolSetup) -> dict:
    """Every input of a run in SI, plus the derived numerics (dt, limits, counts): not the inputs its protocol does not
    read (:func:`mulchwarp.config.unused_inputs`: refused at any value but their defaults), and for a model without a
    film no bond law."""
    from .config import unused_inputs

    m, spec = setup.model, setup.spec
    unused = unused_inputs(type(setup.config)) if hasattr(type(setup.config), "unused") else {}
    config = {k: v for k, v in dataclasses.asdict(setup.config).items() if k not in unused}
    return {
        "protocol": protocol.title,
        "protocol_name": protocol.name,
        "config": config,
        "bond_law": m.bond_law.parameters() if m.node_count else None,
        "force_terms": [t.name for t in setup.solver.force_terms],
        "dt_s": spec.dt_s,
        "stable_dt_s": setup.solver.stable_dt_s,
        "clamp_velocity_simulated_m_s": {k: list(v) for k, v in spec.clamp_velocity_m_s.items()},
        "node_count": m.node_count,
        "bond_count": m.bond_count,
        "facet_count": m.facet_count,
        "total_mass_kg": m.total_mass_kg,
    }


def run_and_report(protocol, setup: ProtocolSetup, out_dir=None, reference=None, write_usd: bool = True, progress=None,
                   overwrite: bool = False, force: bool = False, animate: bool = False,
                   checkpoint_every_s: float | None = DEFAULT_CHECKPOINT_EVERY_S, pictures: bool = True) -> dict:  # fmt: skip
    """Run a built protocol into a run folder: resolved config, curve, USD, summary, pictures (``pictures=False``: none;
    ``mulchwarp replot`` draws them later from the folder).

    Everything that can be checked is checked before any kernel runs (the reference curve,
    the run folder, the run size). summary.json is written as soon as the stepping ends and
    again after post-processing; a failure or a Ctrl-C in post-processing keeps the first one.
    ``checkpoint_every_s``: wall seconds between the run's checkpoints (``mulchwarp resume`` goes on from the last;
    0: at every row; None: none).
    """
    ref = protocol.load_reference(reference) if reference is not None else None
    if checkpoint_every_s is not None:
        check_every_s(checkpoint_every_s)
    size = check_run_size(setup.spec, force=force)
    drive(setup.spec)  # a clamp or body that would jump per step: refused before the folder exists
    m = setup.model
    for w in m.bond_law.diagnostics(m, setup.spec.dt_s).get("warnings", ()):  # e.g. a cohesive film the lattice does not resolve
        log.warning("%s", w)
    log.debug("%s: %d nodes, %d bonds, law %s, dt %.4g s (stable bound %.4g s), force terms %s", setup.spec.name, m.node_count,
              m.bond_count, m.bond_law.name, setup.spec.dt_s, setup.solver.stable_dt_s, [t.name for t in setup.solver.force_terms])  # fmt: skip
    out = prepare_run_dir(out_dir, setup.spec.name, overwrite)
    try:
        resolved = resolved_inputs(protocol, setup)
        write_json_atomic(out / "config.resolved.json", resolved)
        if getattr(setup, "base_bed", None) is not None:  # a soil scene's poured bed (atomically; ~0.1 MB)
            setup.base_bed.save(out / SOIL_BASE_NAME)
        if progress is not False:
            print(f"{setup.spec.name}: {size['text']}", file=sys.stderr, flush=True)
        checkpointer = None
        if checkpoint_every_s is not None:
            run_options = {"reference": None if reference is None else str(Path(reference).resolve()), "write_usd": bool(write_usd),
                           "animate": bool(animate), "pictures": bool(pictures)}  # fmt: skip
            checkpointer = RunCheckpointer(out, checkpoint_every_s, run_options)
        return finish_run(protocol, setup, out, resolved, ref, write_usd, progress, animate, checkpointer, size["estimated_wall_s"],
                          pictures=pictures)  # fmt: skip
    finally:
        unlock(out)


def finish_run(protocol, setup: ProtocolSetup, out: Path, resolved: dict, ref, write_usd: bool, progress, animate: bool,
               checkpointer: RunCheckpointer | None, estimated_wall_s: float | tuple | None = None, resume: Resume | None = None,
               pictures: bool = True) -> dict:  # fmt: skip
    """Step a run (from its start, or ``resume``) into ``out`` and report it; a run that ended drops its checkpoint."""
    usd_path = out / f"{setup.spec.name}.usdc" if write_usd else None
    result = run_protocol(setup.spec, out, usd_path=usd_path, usd_metadata={"protocol": setup.spec.name, "inputs": resolved},
                          progress=progress, usd_display_width_m=getattr(setup.config, "usd_display_width_m", None),
                          estimated_wall_s=estimated_wall_s, checkpointer=checkpointer, resume=resume)  # fmt: skip
    if checkpointer is not None and result.status != "interrupted":
        checkpointer.remove()  # it ended (done, separated, diverged): nothing to go on from
    return report(protocol, setup, result, resolved, ref, out, animate=animate, pictures=pictures)


PASS_THROUGH_LIMIT = 0.10  # the largest overlap allowed, as a fraction of the radius (the soil issue's "10 %")
PASS_THROUGH_CHECKS = (  # summary key, what went into what, what usually causes it
    ("max_soil_body_overlap_ratio", "soil into the bodies (tools, walls)",
     "grains faster than the pair's stiffness stops within 10 % r (--soil-tool-stiffness), or a body mesh not closed"),
    ("max_soil_film_overlap_ratio", "soil into the film",
     "grains thrown faster than the soil-film contact stops within 10 % r at this soil's modulus, or film nodes whose "
     "contact with the grains the step resolves too coarsely (more --film-substeps, or a shorter --dt-s)"),
    ("max_penetration_m", "the film into the bodies", "a body moving too far per step (--dt-s), or a body mesh not closed"),
)


def contact_check(summary: dict, node_radius_m: float, limit: float = PASS_THROUGH_LIMIT) -> dict:
    """Whether nothing passed through anything: each largest overlap a summary reports, as a fraction of the
    radius it is measured against (a grain's; for the film, a node's contact radius), against ``limit``.

    Returns ``{"limit_ratio", "ratios", "held", "warnings"}``; each overlap over the limit is also logged as a
    warning, saying what usually causes it.
    """
    ratios, warnings = {}, []
    for key, what, cause in PASS_THROUGH_CHECKS:
        if key not in summary:
            continue
        value = float(summary[key])
        ratio = value / node_radius_m if key == "max_penetration_m" else value
        ratios[key] = ratio
        if ratio > limit:
            warnings.append(f"the contact did not hold: {what} by {100 * ratio:.3g}% of a radius (more than {100 * limit:.3g}%); "
                            f"usually {cause}")  # fmt: skip
    for w in warnings:
        log.warning("%s", w)
    return {"limit_ratio": limit, "ratios": ratios, "held": not warnings, "warnings": warnings}


def with_contact_check(summary: dict, model) -> dict:
    """``summary`` with its ``contact_check`` (:func:`contact_check`) where it reports an overlap."""
    if any(k in summary for k, _, _ in PASS_THROUGH_CHECKS):
        summary["contact_check"] = contact_check(summary, model.node_radius_m)
    return summary


PICTURES_SKIPPED = "not drawn (--no-pictures, or a sweep or fit trial); `mulchwarp replot` on this folder draws them"


def report(protocol, setup: ProtocolSetup, result: ProtocolResult, resolved: dict, ref, out: Path, animate: bool = False,
           pictures: bool = True) -> dict:  # fmt: skip
    """Write summary.json (first the common part, then the protocol's) and the pictures (``animate``: and animation.gif;
    ``pictures=False``: no pictures, and summary.json's ``pictures`` says so)."""
    f = result.column("force_N")
    summary = common_summary(result, setup.model, float(f.max()) if f.size else 0.0, resolved, out, warn=False)
    summary["postprocessing"] = "pending"
    write_json_atomic(out / "summary.json", summary)
    try:
        summary = with_contact_check({**protocol.summarize(setup, result, resolved, ref, out), "postprocessing": "done"}, setup.model)
        if not pictures:
            summary["pictures"] = PICTURES_SKIPPED
        write_json_atomic(out / "summary.json", summary)
        if pictures:
            protocol.write_pictures(setup, result, summary, out, ref)
        if animate:
            from .animation import animate_run

            animate_run(protocol, setup, result, out)
    except KeyboardInterrupt:
        summary["postprocessing"] = "interrupted: run `mulchwarp replot` on this folder to finish it"
        write_json_atomic(out / "summary.json", summary)
        log.warning("post-processing interrupted; summary.json holds the run's first summary (replot finishes it)")
        summary["status"] = "interrupted"
    except Exception as exc:  # noqa: BLE001 - a post-processing failure must not lose the run
        summary["postprocessing"] = f"failed: {type(exc).__name__}: {exc}"
        write_json_atomic(out / "summary.json", summary)
        log.error("post-processing failed (%s: %s); summary.json and curve.csv are kept", type(exc).__name__, exc)
    return summary


def load_result(run_dir, summary: dict | None = None) -> ProtocolResult:
    """A run folder back as a ProtocolResult: rows from curve.csv, kept frames from the USD file (none without one)."""
    from .usd import find_usd, read_run_usd

    run_dir = Path(run_dir)
    columns, rows = read_curve(run_dir)
    frames = []
    try:
        find_usd(run_dir)
        has_usd = True
    except FileNotFoundError:
        has_usd = False
    if has_usd and rows.size:
        run = read_run_usd(run_dir)
        t, e = rows[:, columns.index("time_s")], rows[:, columns.index("elongation")]
        frames = [
            Frame(k, float(ts), float(np.interp(ts, t, e)), run.node_pos_m[k], run.bond_intact[k], run.bond_strain[k],
                  soil_pos_m=None if run.soil_pos_m is None else run.soil_pos_m[k], body_matrix=None if run.body_matrix is None else run.body_matrix[k])
            for k, ts in enumerate(run.time_s)
        ]  # fmt: skip
    summary = summary or {}
    return ProtocolResult(
        status=summary.get("status", "unknown"),
        message=summary.get("message", "rebuilt from curve.csv"),
        columns=columns,
        rows=rows,
        frames=frames,
        steps=int(summary.get("steps", 0)),
        wall_s=float(summary.get("wall_time_s", 0.0) or 0.0),
        first_break=summary.get("first_break") or summary.get("first_break_position"),
        separation_elongation=summary.get("elongation_at_separation"),
        final_bond_rest_length_m=None,
    )
