"""Both CPU cores for one film (two overlapping halves, each stepped on its own thread, merged every few steps) or one soil.

Warp runs a CPU kernel on one core. A film-only step (bonds, gravity) only couples a node to
its bond neighbours, so information moves one bond per step. :class:`TwoPartStepper` splits
the nodes in two *owned* halves along the film's long axis; each half gets its own copy of
the film made of its owned nodes plus every node within ``halo_hops`` bonds of them (the
halo), with the bonds among those nodes in their global order. Each copy is stepped up to
``halo_hops`` steps on its own thread (a replayed graph; Warp releases the GIL in a launch),
after which its owned nodes and bonds are still exact: the wrong values that start at the
halo's cut edge move inwards one bond per step and have not reached them. The halves then
swap their halos (each copies the other's owned values into its halo) and go on.

Every owned node sums the same bond forces in the same order as the one-thread step, so the
result is **bit-identical** to :meth:`mulchwarp.solver.Solver.advance` on one thread (tested),
the halo's redundant work (about ``2 halo_hops`` cells of the film's length) is the price.
Used by the solver for CPU models with only film force terms (no bodies, soil or
self-contact), see :func:`eligible`.

With soil, :class:`SoilPairStepper` splits the step's largest part instead: the particle
pairs, a gather over each particle's Verlet list, in two ranges of particles on two threads
every step (also bit-identical), see :func:`soil_eligible`.
"""

from __future__ import annotations

import logging
import os
import time
import weakref
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from .errors import InputError
from .fpmode import flush_subnormals, set_flush

log = logging.getLogger(__name__)

#: Default halo depth [bonds] = the most steps a half takes between swaps.
HALO_HOPS = 10
#: Smallest film (nodes) stepped on two threads when ``threads`` is automatic.
AUTO_MIN_NODES = 4000
#: Fewest free soil particles whose pair contacts are split over two threads when ``threads`` is automatic.
AUTO_MIN_PARTICLES = 2000


def auto_threads() -> int:
    """Threads for a run that does not say: 2 where the machine has 2 or more cores, else 1."""
    return 2 if (os.cpu_count() or 1) >= 2 else 1


def eligible(solver) -> str | None:
    """None if ``solver``'s steps can be split over two threads, else why not."""
    m = solver.model
    if not wp.get_device(m.device).is_cpu:
        return "not a CPU device"
    if m.bodies is not None or m.soil is not None or solver.constraints:
        return "the step has contact, soil or self-contact stages"
    names = {t.name for t in solver.force_terms}
    if not names <= {"bonds", "gravity"}:
        return f"force terms {sorted(names - {'bonds', 'gravity'})} are not split"
    if m.node_count == m.bond_count:
        return "as many nodes as bonds (per-node and per-bond arrays could not be told apart)"
    return None


def soil_eligible(solver) -> str | None:
    """None if ``solver``'s soil particle pairs can be evaluated on two threads (:class:`SoilPairStepper`), else why not."""
    m = solver.model
    if not wp.get_device(m.device).is_cpu:
        return "not a CPU device"
    if m.soil is None or solver.soil is None:
        return "no soil"
    if m.soil.count < 2:
        return "fewer than two particles"
    return None


def split_blocker(solver) -> str | None:
    """Why ``solver``'s steps cannot go on two threads (:func:`soil_eligible` with soil, else :func:`eligible`), or None."""
    return soil_eligible(solver) if solver.model.soil is not None else eligible(solver)


def hop_distance(node_count: int, bond_nodes: np.ndarray, sources: np.ndarray, limit: int) -> np.ndarray:
    """(N,) bonds from the nearest of ``sources`` (breadth first over every bond), ``limit + 1`` beyond ``limit``."""
    import scipy.sparse as sp

    i, j = bond_nodes[:, 0], bond_nodes[:, 1]
    adj = sp.csr_matrix((np.ones(2 * len(i), dtype=np.int8), (np.r_[i, j], np.r_[j, i])), shape=(node_count, node_count))
    dist = np.full(node_count, limit + 1, dtype=np.int64)
    frontier = np.zeros(node_count, dtype=bool)
    frontier[sources] = True
    dist[sources] = 0
    for d in range(1, limit + 1):
        reached = (adj @ frontier.astype(np.int8)) > 0
        new = reached & (dist > limit)
        if not new.any():
            break
        dist[new] = d
        frontier = new
    return dist


def _owned_array(host: np.ndarray, dtype, device):
    """A Warp array with its own memory (a CPU array made from NumPy may alias it, and these are temporaries)."""
    return wp.array(np.ascontiguousarray(host), dtype=dtype, device=device, copy=True)


class _PartModel:
    """The model seen by one half: its nodes and bonds (in global order), everything else the global model's."""

    def __init__(self, model, nodes: np.ndarray, bonds: np.ndarray):
        self._model = model
        self._nodes = nodes
        self._bonds = bonds
        self.node_count = int(nodes.size)
        self.bond_count = int(bonds.size)
        local = np.full(model.node_count, -1, dtype=np.int64)
        local[nodes] = np.arange(nodes.size)
        bond_nodes = local[model.film.bond_nodes[bonds]]
        assert np.all(bond_nodes >= 0), "a half's bond reaches outside its nodes"
        self.bond_nodes = _owned_array(bond_nodes.astype(np.int32), wp.vec2i, model.device)
        self.law_arrays = {k: self._take(v) for k, v in model.law_arrays.items()}
        # every per-node and per-bond array now: an array made during a graph capture (a first use inside a step)
        # belongs to the capture and its memory is reused afterwards
        self._cache: dict = {k: self._take(v) for k, v in vars(model).items() if isinstance(v, (wp.array, np.ndarray))}

    def _take(self, value):
        m = self._model
        if isinstance(value, wp.array) and value.ndim == 1:
            if value.shape[0] == m.node_count:
                return _owned_array(value.numpy()[self._nodes], value.dtype, value.device)
            if value.shape[0] == m.bond_count:
                return _owned_array(value.numpy()[self._bonds], value.dtype, value.device)
        if isinstance(value, np.ndarray) and value.ndim >= 1:
            if value.shape[0] == m.node_count:
                return value[self._nodes]
            if value.shape[0] == m.bond_count:
                return value[self._bonds]
        return value

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        cache = self.__dict__["_cache"]
        if name not in cache:
            cache[name] = self._take(getattr(self.__dict__["_model"], name))
        return cache[name]


class _PartControl:
    """A half's view of the Control: the drive velocities of its nodes (refreshed before each advance)."""

    def __init__(self, n: int, device):
        self.node_drive_velocity = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.max_drive_speed_m_s = 0.0


def inert_bonds(model) -> np.ndarray:
    """(B,) bool: bonds between two nodes of the same clamp with every axis locked. The clamp moves them rigidly, so
    their length stays the rest length (to rounding) and their force acts only on nodes that ignore forces: a step
    may skip them (their state never changes: intact, no failure force)."""
    bn = model.film.bond_nodes
    locked, group = model.node_dof_locked_np, model.node_group_np
    i, j = bn[:, 0], bn[:, 1]
    return (locked[i] == 7) & (locked[j] == 7) & (group[i] == group[j]) & (group[i] >= 0)


class _Half:
    def __init__(self, solver, owned: np.ndarray, dist: np.ndarray, halo_hops: int, active: np.ndarray):
        from .model import State

        model = solver.model
        self.nodes = np.flatnonzero(dist <= halo_hops)  # sorted: the global order
        inside = np.zeros(model.node_count, dtype=bool)
        inside[self.nodes] = True
        bn = model.film.bond_nodes
        self.bonds = np.flatnonzero(inside[bn[:, 0]] & inside[bn[:, 1]] & active)
        self.owned_nodes = owned  # global indices (sorted)
        self.model = _PartModel(model, self.nodes, self.bonds)
        # the half steps with a solver of the whole's own kind (this module is the solver's helper; it imports none)
        self.solver = type(solver)(self.model, damping=solver.damping, graph_steps=halo_hops, max_speed_m_s=solver.max_speed_m_s,
                                   enforce_stable_dt=False, force_terms=solver.force_terms)  # fmt: skip
        self.state = State(self.model)
        self.control = _PartControl(self.nodes.size, model.device)
        self.local = np.full(model.node_count, -1, dtype=np.int64)
        self.local[self.nodes] = np.arange(self.nodes.size)
        self.bond_local = np.full(model.bond_count, -1, dtype=np.int64)
        self.bond_local[self.bonds] = np.arange(self.bonds.size)


def _rows(arr) -> np.ndarray:
    """A 1-D NumPy view of a CPU Warp array, one opaque item per element (a vec3d is 24 bytes): fancy indexing
    of whole rows is several times faster on it than on an (N, 3) view."""
    host = arr.numpy()
    if host.ndim == 1:
        return host
    if not host.flags.c_contiguous:  # pragma: no cover - Warp's CPU arrays are contiguous
        raise ValueError("a non-contiguous array cannot be viewed by rows")
    return host.view(np.dtype((np.void, host.itemsize * int(np.prod(host.shape[1:]))))).reshape(-1)


def _replay_until(graph, flush: bool) -> float:
    """Replay ``graph`` in this thread with its flushing mode; return the clock (``time.perf_counter``) at its end."""
    with flush_subnormals(flush):
        wp.capture_launch(graph)
        return time.perf_counter()


def _replay(graph, flush: bool) -> float:
    """:func:`_replay_until`, returning the seconds it took."""
    t = time.perf_counter()
    return _replay_until(graph, flush) - t


class TwoPartStepper:
    """Advance a film-only model on two threads, bit-identical to one (see the module docstring).

    Args:
        solver: the :class:`mulchwarp.solver.Solver` whose steps are split (its damping and force terms).
        halo_hops: halo depth [bonds] and the most steps between swaps (>= 1).
    """

    def __init__(self, solver, halo_hops: int | None = None):
        why = eligible(solver)
        if why is not None:
            raise InputError(f"threads: this model's steps cannot be split over two threads ({why}); use threads = 1")
        halo_hops = HALO_HOPS if halo_hops is None else halo_hops
        if int(halo_hops) < 1:
            raise InputError(f"halo_hops must be an integer >= 1, got {halo_hops!r}")
        self.halo_hops = int(halo_hops)
        self.flush = solver.flush_subnormals
        self.term_ids = tuple(id(t) for t in solver.force_terms)  # the terms the halves step (the solver checks it)
        model = solver.model
        self.model = model
        rest = model.film.node_pos_m
        bn = model.film.bond_nodes
        active = ~inert_bonds(model)
        # split along the film's long axis where the work (a node and each active bond it starts) is halved
        axis = int(np.argmax(np.ptp(rest, axis=0)))
        order = np.lexsort((np.arange(model.node_count), rest[:, axis]))
        work = 1.0 + np.bincount(bn[active, 0], minlength=model.node_count)
        cut = int(np.searchsorted(np.cumsum(work[order]), 0.5 * work.sum()))
        cut = min(max(cut, 1), model.node_count - 1)
        owned = [np.sort(order[:cut]), np.sort(order[cut:])]
        self.halves = [_Half(solver, o, hop_distance(model.node_count, bn, o, self.halo_hops), self.halo_hops, active) for o in owned]
        owner = np.zeros(model.node_count, dtype=np.int64)
        owner[owned[1]] = 1
        bond_owner = owner[bn[:, 0]]
        self.owned_bonds = [np.flatnonzero((bond_owner == p) & active) for p in (0, 1)]
        self.inert_bond_count = int((~active).sum())
        self._inert = np.flatnonzero(~active)
        self._inert_nodes = np.unique(bn[self._inert])
        self._inert_seen: tuple | None = None  # (positions of their nodes, drive velocities) when last found at rest
        self._inert_warned = False
        # per half: what it owns (global -> its local) and what its halo takes from the other half
        self._own, self._halo = [], []
        for p, h in enumerate(self.halves):
            other = self.halves[1 - p]
            own_n, own_b = h.owned_nodes, self.owned_bonds[p]
            self._own.append((own_n, h.local[own_n], own_b, h.bond_local[own_b]))
            halo_n = np.setdiff1d(h.nodes, own_n, assume_unique=True)
            halo_b = np.setdiff1d(h.bonds, own_b, assume_unique=True)
            self._halo.append((h.local[halo_n], other.local[halo_n], h.bond_local[halo_b], other.bond_local[halo_b]))
        self.redundancy = (sum(h.nodes.size for h in self.halves) - model.node_count) / model.node_count
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mulchwarp-half")
        # a new thread inherits its creator's floating-point mode; start from the default, each replay sets its own
        self._pool.submit(set_flush, False).result()
        weakref.finalize(self, self._pool.shutdown, wait=False)  # the worker thread goes with the stepper
        self._names: tuple | None = None
        self._swap_plan: list | None = None
        self._half_rows: list | None = None
        self.busy_s = [0.0, 0.0]  # seconds each half spent stepping, and the first thread waiting for the second
        self.wait_s = 0.0
        log.info("two threads: halves of %d and %d nodes (halo %d bonds deep, %.0f %% more nodes; %d bonds inside clamps skipped)",
                 self.halves[0].nodes.size, self.halves[1].nodes.size, self.halo_hops, 100 * self.redundancy, self.inert_bond_count)  # fmt: skip

    # -- state transfer (CPU arrays: NumPy views, no copies of whole arrays) ------------------------------------------

    def _array_names(self, state) -> tuple:
        if self._names is None:
            m = self.model
            node, bond = [], []
            for name, arr in state.arrays().items():
                if name in ("node_force",):
                    continue  # zero between steps
                if arr.shape[0] == m.node_count:
                    node.append(name)
                elif arr.shape[0] == m.bond_count:
                    bond.append(name)
            self._names = (tuple(node), tuple(bond))
        return self._names

    def _views(self, state) -> dict:
        """Row views (:func:`_rows`) of ``state``'s per-node and per-bond arrays, by name."""
        nodes, bonds = self._array_names(state)
        return {name: _rows(getattr(state, name)) for name in (*nodes, *bonds)}

    def _half_views(self) -> list:
        """Per half: its state's row views, and its drive velocities' (made once: the halves' arrays are never
        reallocated, and a view costs a Warp ``numpy()`` call)."""
        if self._half_rows is None:
            self._half_rows = [(self._views(h.state), _rows(h.control.node_drive_velocity)) for h in self.halves]
        return self._half_rows

    def _scatter(self, state, control) -> None:
        nodes, bonds = self._array_names(state)
        glob = self._views(state)
        drive = _rows(control.node_drive_velocity)
        step, clock = state.sim_step.numpy(), state.sim_time.numpy()
        for h, (rows, h_drive) in zip(self.halves, self._half_views()):
            for name in nodes:
                np.take(glob[name], h.nodes, out=rows[name])
            for name in bonds:
                np.take(glob[name], h.bonds, out=rows[name])
            h.state.sim_step.numpy()[:] = step
            h.state.sim_time.numpy()[:] = clock
            np.take(drive, h.nodes, out=h_drive)
            h.control.max_drive_speed_m_s = control.max_drive_speed_m_s

    def _swap_halos(self, state) -> None:
        if self._swap_plan is None:
            nodes, bonds = self._array_names(state)
            views = self._half_views()
            plan = []
            for p in (0, 1):
                (mine, _), (theirs, _) = views[p], views[1 - p]
                dst_n, src_n, dst_b, src_b = self._halo[p]
                plan += [(mine[n], dst_n, theirs[n], src_n) for n in nodes]
                plan += [(mine[n], dst_b, theirs[n], src_b) for n in bonds]
            self._swap_plan = plan
        for dst, dst_idx, src, src_idx in self._swap_plan:
            dst[dst_idx] = src[src_idx]

    def _gather(self, state) -> None:
        nodes, bonds = self._array_names(state)
        glob = self._views(state)
        for p, (rows, _) in enumerate(self._half_views()):
            glob_n, loc_n, glob_b, loc_b = self._own[p]
            for name in nodes:
                glob[name][glob_n] = rows[name][loc_n]
            for name in bonds:
                glob[name][glob_b] = rows[name][loc_b]
        state.sim_step.numpy()[:] = self.halves[0].state.sim_step.numpy()
        state.sim_time.numpy()[:] = self.halves[0].state.sim_time.numpy()

    # -- stepping -----------------------------------------------------------------------------------------------------

    def inert_bonds_hold(self, state, control) -> bool:
        """True if every skipped bond is at its rest length and its two nodes are driven alike in ``state`` and
        ``control`` (as a clamp moves them); a state that breaks that (a clamp started stretched, drive velocities
        written by hand) is stepped on one thread, where those bonds act as always."""
        if not self._inert.size:
            return True
        drive = control.node_drive_velocity.numpy()
        seen = self._inert_seen
        near = np.take(_rows(state.node_pos), self._inert_nodes)
        if seen is not None and np.array_equal(near, seen[0]) and np.array_equal(drive, seen[1]):
            return True  # as this stepper left them (checked then): still at rest
        bn = self.model.film.bond_nodes[self._inert]
        pos = state.node_pos.numpy()
        length = np.linalg.norm(pos[bn[:, 1]] - pos[bn[:, 0]], axis=1)
        rest = self.model.bond_initial_length_np[self._inert]
        rest_now = getattr(state, "bond_rest_length", None)  # a plastic law's current rest length
        if rest_now is not None:
            rest = rest_now.numpy()[self._inert]
        ok = bool(np.all(np.abs(length - rest) <= 1e-9 * rest)) and bool(np.array_equal(drive[bn[:, 0]], drive[bn[:, 1]]))
        ok = ok and bool(np.all(state.bond_broken_step.numpy()[self._inert] < 0))
        self._inert_seen = None
        if not ok and not self._inert_warned:
            log.info("two threads: a bond inside a clamp is stretched or its nodes are driven apart: stepping on one thread")
            self._inert_warned = True
        return ok

    def advance(self, state, control, dt: float, steps: int) -> bool:
        """Advance ``state`` in place by ``steps`` steps of dt [s] (already checked by the caller); False (and nothing
        done) when the skipped bonds would not stay at rest (:meth:`inert_bonds_hold`): the caller steps on one thread."""
        steps = int(steps)
        if steps <= 0:
            return True
        if not self.inert_bonds_hold(state, control):
            return False
        self._scatter(state, control)
        left = steps
        while left > 0:
            n = min(self.halo_hops, left)
            sizes = [n] if n == self.halo_hops else [1 << b for b in range(n.bit_length() - 1, -1, -1) if n >> b & 1]
            for size in sizes:  # replayed graphs of halo_hops steps, or powers of two for what is left
                # capture in this thread (two captures may not run at once), replay on both
                graphs = [h.solver._graph(h.state, h.control, None, dt, size) for h in self.halves]
                job = self._pool.submit(_replay, graphs[1], self.flush)
                t0 = time.perf_counter()
                wp.capture_launch(graphs[0])  # this thread's mode is the caller's (Solver.advance sets it)
                t1 = time.perf_counter()
                self.busy_s[1] += job.result()
                self.busy_s[0] += t1 - t0
                self.wait_s += time.perf_counter() - t1
                left -= size
                self._swap_halos(state)
        self._gather(state)
        # the clamps moved them rigidly: remember where, so the next call need not measure them again
        self._inert_seen = (np.take(_rows(state.node_pos), self._inert_nodes), control.node_drive_velocity.numpy().copy())
        return True

    def close(self) -> None:
        self._pool.shutdown(wait=True)


class SoilPairStepper:
    """Advance a model with soil on two threads: each step, the particle-particle contacts of two ranges of
    particles at once, then the rest of the step on one thread.

    :func:`kernels.soil.soil_pair_forces` writes only its own particles' force, torque and
    histories (a gather), and they are the same operations in the same order whichever thread
    runs them, so the result is **bit-identical** to one thread (tested). The two threads meet
    once per step (the pairs read every particle's position of the step's start), so each step
    is three replayed graphs: the two ranges' pairs, then the rest of the step (bodies, film, the
    film's bonds, the integration). The ranges first split the work (free particles, weighted by
    their listed neighbours; fixed particles evaluate no pairs); after each chunk the cut moves
    half way to where both threads would have finished together (:meth:`_rebalance`).

    With the film in sub-steps (``film_substeps`` > 1) the split is another (:meth:`_advance_pipelined`): the worker
    takes every particle's pairs and body contacts, and this thread at the same time the film's constraints of the
    step before and the film's sub-steps. These read the particles' positions and write the film's nodes, the film
    contacts' histories and the particles' shares of those contacts, kept per sub-step
    (:meth:`mulchwarp.soil.SoilForces.film_buffers`); the rest of the step adds the shares after the bodies' contacts,
    the same additions in the same order as one thread makes.

    Args:
        solver: the :class:`mulchwarp.solver.Solver` whose steps are split (:func:`soil_eligible`).
    """

    def __init__(self, solver):
        why = soil_eligible(solver)
        if why is not None:
            raise InputError(f"threads: this model's soil cannot be stepped on two threads ({why}); use threads = 1")
        self.solver = solver
        self.soil = solver.soil
        self.flush = solver.flush_subnormals
        self.term_ids = tuple(id(t) for t in solver.force_terms)
        self.cut: int | None = None  # particles [0, cut) on this thread, [cut, count) on the other
        self.recuts = 0  # times the cut moved to even out the threads' measured busy time
        self._graphs: dict = {}  # the rest of the step, per (state, control, contacts, dt, list versions)
        self._pair_graphs: dict = {}  # the two ranges' pairs, per (that key, cut)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mulchwarp-soil")
        self._pool.submit(set_flush, False).result()  # a new thread inherits its creator's mode; each replay sets its own
        weakref.finalize(self, self._pool.shutdown, wait=False)
        self.busy_s = [0.0, 0.0]
        self.wait_s = 0.0

    def _work(self, state) -> np.ndarray:
        """Each particle's pair work: 1 + its listed neighbours if free, 0 if fixed (it evaluates no pairs)."""
        p = self.soil.soil.count
        free = self.soil.soil.fixed.numpy() == 0
        listed = (state.soil_nbr.numpy().reshape(p, -1) >= 0).sum(axis=1)
        return free * (1.0 + listed)

    def _split(self, work: np.ndarray, share: float = 0.5) -> int:
        """Where this thread's ``share`` of the pair ``work`` (:meth:`_work`) ends."""
        cut = int(np.searchsorted(np.cumsum(work), share * work.sum()))
        return min(max(cut, 1), self.soil.soil.count - 1)

    def _rebalance(self, state, busy: tuple) -> None:
        """Move the cut half way to where both threads would have finished together over the last chunk (``busy``: this
        thread's seconds, the worker's from each hand-over, its wake-up included): the cores of a VM need not be equally
        fast, nor the work per listed neighbour equal. Any cut gives the same bits."""
        b0, b1 = busy
        if b0 <= 0.0 or b1 <= 0.0 or abs(b0 - b1) <= 0.05 * (b0 + b1):
            return
        work = self._work(state)
        w0, w1 = float(work[: self.cut].sum()), float(work[self.cut :].sum())
        if w0 <= 0.0 or w1 <= 0.0:
            return
        s0, s1 = w0 / b0, w1 / b1  # work per second on each thread
        cut = (self.cut + self._split(work, s0 / (s0 + s1))) // 2  # half way there: the timings are noisy
        if abs(cut - self.cut) > 0.005 * self.soil.soil.count:
            self.cut = cut
            self.recuts += 1
            self._pair_graphs.clear()

    def _step_graphs(self, state, control, contacts, dt: float) -> tuple:
        """The replayed graphs of one step: (pairs of [0, cut), pairs of [cut, count), the rest of the step)."""
        solver, soil = self.solver, self.soil
        key = solver._graph_key(state, control, contacts, dt)
        rest = self._graphs.get(key)
        if rest is None:
            self._forget_some()
            soil.pairs_elsewhere = True
            try:
                graph = solver._capture(lambda: solver._step(state, state, control, contacts, dt))
            finally:
                soil.pairs_elsewhere = False
            rest = self._graphs[key] = (graph, state, control, contacts)  # the arrays stay alive with their graphs
        if self.cut is None:
            self.cut = self._split(self._work(state))
        pairs = self._pair_graphs.get((key, self.cut))
        if pairs is None:
            ranges = ((0, self.cut), (self.cut, soil.soil.count - self.cut))
            pairs = self._pair_graphs[(key, self.cut)] = tuple(
                solver._capture(lambda f=f, n=n: soil.eval_pairs(state, state, 2, dt, f, n)) for f, n in ranges)
        return pairs[0], pairs[1], rest[0]

    def _forget_some(self) -> None:
        if len(self._graphs) > 8:
            self._graphs.clear()
            self._pair_graphs.clear()

    def _pipeline_graphs(self, state, control, contacts, dt: float) -> tuple:
        """The graphs of a step with the film in sub-steps (:meth:`_advance_pipelined`): (the film's constraints without
        the bodies' advance, the film's sub-steps, the particles' pairs and body contacts, the rest of the step)."""
        solver, soil, model = self.solver, self.soil, self.solver.model
        soil.film_buffers(solver.film_substeps)  # made before the key is taken (making them bumps the soil's graph version)
        key = ("pipelined", solver._graph_key(state, control, contacts, dt))
        kept = self._graphs.get(key)
        if kept is None:
            self._forget_some()

            def constraints():
                for c in solver.constraints:
                    if hasattr(c, "advance_bodies"):
                        c.apply(model, state, control, dt, advance=False)
                    else:
                        c.apply(model, state, control, dt)

            def film():
                solver.film_substeps_part(state, control, contacts, dt, kept=True)

            def particles():
                soil.eval_pairs(state, state, 2, dt, 0, soil.soil.count)
                soil.eval_rest(model, state, state, control, state.node_force, 2, dt, parts=soil.BODIES)

            def rest():
                soil.add_film_contacts(state, solver.film_substeps)
                soil.integrate(model, state, state, control, dt)
                for c in solver.constraints:
                    if hasattr(c, "advance_bodies"):
                        c.advance_bodies(model, state, control, dt)

            graphs = tuple(solver._capture(fn) for fn in (constraints, film, particles, rest))
            kept = self._graphs[key] = (graphs, state, control, contacts)  # the arrays stay alive with their graphs
        return kept[0]

    def advance(self, state, control, dt: float, steps: int, contacts=None) -> None:
        """Advance ``state`` in place by ``steps`` steps of dt [s] (already checked by the caller)."""
        solver = self.solver
        if solver.effective_film_substeps() > 1:
            return self._advance_pipelined(state, control, dt, steps, contacts)
        left = int(steps)
        while left > 0:
            ok = solver._prepare_chunk(state, control, dt, min(solver.graph_steps, left))
            mine, theirs, rest = self._step_graphs(state, control, contacts, dt)
            busy = [0.0, 0.0]  # this thread's replays; the worker's from each hand-over to its end (its wake-up included)
            for _ in range(ok):
                t0 = time.perf_counter()
                job = self._pool.submit(_replay_until, theirs, self.flush)
                wp.capture_launch(mine)  # this thread's mode is the caller's (Solver.advance sets it)
                self._meet(job, t0, busy)
                wp.capture_launch(rest)
            self.busy_s[0] += busy[0]
            self.busy_s[1] += busy[1]
            if ok >= 8 and busy[0] + busy[1] > 2e-3:
                self._rebalance(state, busy)
            left -= ok

    def _meet(self, job, t0: float, busy: list) -> None:
        """Wait for the worker's ``job`` (handed over at ``t0``); add both threads' busy time since to ``busy``."""
        t1 = time.perf_counter()
        t_end = job.result()
        self.wait_s += time.perf_counter() - t1
        busy[0] += t1 - t0
        busy[1] += t_end - t0

    def _advance_pipelined(self, state, control, dt: float, steps: int, contacts) -> None:
        """With the film in sub-steps: the worker evaluates every particle's pairs and body contacts while this thread
        holds the film out of the tools for the step before (all but the bodies' advance, which the rest of that step
        made) and runs this step's film sub-steps, their grains' shares kept; then the rest: the kept shares added,
        the particles integrated, the bodies advanced. The last step of a chunk takes its film constraints after its
        rest, so a chunk ends with whole steps. Each array sees the operations of one thread in the same order."""
        solver = self.solver
        left = int(steps)
        while left > 0:
            ok = solver._prepare_chunk(state, control, dt, min(solver.graph_steps, left))
            constraints, film, particles, rest = self._pipeline_graphs(state, control, contacts, dt)
            busy = [0.0, 0.0]
            for k in range(ok):
                t0 = time.perf_counter()
                job = self._pool.submit(_replay_until, particles, self.flush)
                if k > 0:
                    wp.capture_launch(constraints)  # the step before's
                wp.capture_launch(film)
                self._meet(job, t0, busy)
                wp.capture_launch(rest)
            wp.capture_launch(constraints)  # the chunk's last step's
            self.busy_s[0] += busy[0]
            self.busy_s[1] += busy[1]
            left -= ok

    def close(self) -> None:
        self._pool.shutdown(wait=True)
