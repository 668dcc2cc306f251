"""Explicit solver: one step is bond forces (with failure update) -> node integration.

``solver.step(state_in, state_out, control, dt)`` launches the two kernels of one
step; ``state_in`` and ``state_out`` may be the same object (in place), which is
what :meth:`Solver.advance` does for many steps per Python call, replaying a
captured graph of ``graph_steps`` steps (CPU and CUDA) so the host is not the
bottleneck.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import warp as wp

from mulchwarp import kernels

from .bondlaw import ElasticBond, ElastoplasticBond, ViscoelasticBond
from .errors import DivergenceError, InputError, require_range
from .model import Control, Model, State

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Measurement:
    """Scalar observables of a state and the bond forces on each clamp.

    Attributes:
        step: solver steps taken.
        time_s: simulated time [s].
        kinetic_energy_J: kinetic energy of the free DOFs [J].
        elastic_energy_J: energy stored in intact bonds [J].
        max_speed_m_s: largest node speed [m/s].
        clamp_force_N: for each clamp, the force the clamp exerts on the film [N]
            (minus the sum of bond forces on its nodes).
        broken_bonds: number of broken bonds.
    """

    step: int
    time_s: float
    kinetic_energy_J: float
    elastic_energy_J: float
    max_speed_m_s: float
    clamp_force_N: dict
    broken_bonds: int


class Solver:
    """Semi-implicit Euler with Cundall local damping, DOF masks and bond failure.

    Args:
        model: the Model.
        damping: Cundall local damping coefficient in [0, 1) (0: undamped).
        gravity_m_s2: gravity vector [m/s^2]; off (zero) in the paper's protocols.
        graph_steps: steps per captured graph in :meth:`advance`.
        max_speed_m_s: a node faster than this counts as divergence (default 100 x wave speed).
        enforce_stable_dt: :meth:`advance` refuses a dt above the stable limit (InputError).
    """

    def __init__(
        self,
        model: Model,
        damping: float = 0.0,
        gravity_m_s2=(0.0, 0.0, 0.0),
        graph_steps: int = 50,
        max_speed_m_s=None,
        enforce_stable_dt: bool = True,
    ):
        self.model = model
        self.damping = require_range("damping", damping, 0.0, 1.0, hi_open=True)
        g = np.asarray(gravity_m_s2, dtype=np.float64).reshape(-1)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise InputError(f"gravity_m_s2 must be 3 finite numbers, got {gravity_m_s2!r}")
        self.gravity_m_s2 = wp.vec3d(*g)
        if int(graph_steps) < 1:
            raise InputError(f"graph_steps must be an integer >= 1, got {graph_steps!r}")
        self.graph_steps = int(graph_steps)
        self.max_speed_m_s = float(max_speed_m_s) if max_speed_m_s is not None else 100.0 * model.material.wave_speed_m_s
        self.enforce_stable_dt = bool(enforce_stable_dt)
        d = model.device
        self._node_force = wp.zeros(model.node_count, dtype=wp.vec3d, device=d)
        self._scratch_force = wp.zeros(model.node_count, dtype=wp.vec3d, device=d)
        self._bond_strain = wp.zeros(model.bond_count, dtype=wp.float32, device=d)
        self._group_force = wp.zeros(max(1, len(model.clamp_names)), dtype=wp.vec3d, device=d)
        self._scalars = wp.zeros(3, dtype=wp.float64, device=d)  # kinetic, elastic, max speed
        self._nonfinite = wp.zeros(1, dtype=wp.int32, device=d)
        self._graphs: dict = {}
        self.last_dt_s: float | None = None
        self._checked_dt_s: float | None = None

    @property
    def stable_dt_s(self) -> float:
        """The model's stable time-step bound [s]."""
        return self.model.stable_time_step()

    # -- one step ---------------------------------------------------------------------------

    def step(self, state_in: State, state_out: State, control: Control, dt: float) -> None:
        """Advance one step of dt [s] from state_in to state_out (may be the same object)."""
        self.last_dt_s = float(dt)
        self._bond_forces(state_in, state_out, self._node_force, update_failure=True, dt=dt)
        self._integrate(state_in, state_out, control, dt)

    def _bond_forces(self, state_in: State, state_out: State, node_force, update_failure: bool, dt: float = 0.0) -> None:
        m, law = self.model, self.model.bond_law
        upd = (2 if state_in is state_out else 1) if update_failure else 0
        comp = 1 if m.compression else 0
        if isinstance(law, ElasticBond):
            wp.launch(
                kernels.bond_forces_elastic,
                dim=m.bond_count,
                inputs=[m.bond_nodes, m.bond_params, comp, upd,
                        state_in.node_pos, state_in.sim_step, state_in.bond_broken_step, state_in.bond_failure_force],
                outputs=[state_out.bond_broken_step, state_out.bond_failure_force, node_force],
                device=m.device,
            )  # fmt: skip
        elif isinstance(law, ElastoplasticBond):
            wp.launch(
                kernels.bond_forces_elastoplastic,
                dim=m.bond_count,
                inputs=[m.bond_nodes, m.bond_params, m.bond_law_params, m.hardening_table, m.hardening_table_size, comp, upd,
                        state_in.node_pos, state_in.sim_step, state_in.bond_broken_step, state_in.bond_failure_force,
                        state_in.bond_rest_length],
                outputs=[state_out.bond_broken_step, state_out.bond_failure_force, state_out.bond_rest_length, node_force],
                device=m.device,
            )  # fmt: skip
        elif isinstance(law, ViscoelasticBond):
            wp.launch(
                kernels.bond_forces_viscoelastic,
                dim=m.bond_count,
                inputs=[m.bond_nodes, m.bond_params, m.bond_law_params, comp, upd, wp.float64(dt),
                        state_in.node_pos, state_in.node_vel, state_in.sim_step, state_in.bond_broken_step,
                        state_in.bond_failure_force, state_in.bond_maxwell_force],
                outputs=[state_out.bond_broken_step, state_out.bond_failure_force, state_out.bond_maxwell_force, node_force],
                device=m.device,
            )  # fmt: skip
        else:  # pragma: no cover - the builder rejects other laws
            raise InputError(f"unsupported bond law {type(law).__name__}")

    def _integrate(self, state_in: State, state_out: State, control: Control, dt: float) -> None:
        m = self.model
        wp.launch(
            kernels.node_integrate,
            dim=m.node_count,
            inputs=[m.node_inv_mass, m.node_dof_locked, self.gravity_m_s2, wp.float64(self.damping), wp.float64(dt),
                    control.node_drive_velocity, state_in.node_pos, state_in.node_vel, state_in.sim_step,
                    state_in.sim_time, self._node_force],
            outputs=[state_out.node_pos, state_out.node_vel, state_out.sim_step, state_out.sim_time],
            device=m.device,
        )  # fmt: skip

    # -- many steps -------------------------------------------------------------------------

    def advance(self, state: State, control: Control, dt: float, steps: int) -> None:
        """Advance ``state`` in place by ``steps`` steps of dt [s], replaying captured graphs."""
        steps = int(steps)
        if steps <= 0:
            return
        if self.enforce_stable_dt and dt != self._checked_dt_s:
            self.model.check_time_step(dt)
            self._checked_dt_s = dt
        self.last_dt_s = float(dt)
        full, rest = divmod(steps, self.graph_steps)
        if full:
            graph = self._graph(state, control, float(dt))
            for _ in range(full):
                wp.capture_launch(graph)
        for _ in range(rest):
            self.step(state, state, control, dt)

    def _graph(self, state: State, control: Control, dt: float):
        key = (id(state), id(control), dt)
        graph = self._graphs.get(key)
        if graph is None:
            if len(self._graphs) > 8:
                self._graphs.clear()
            # Load (compile) our kernel modules first; force_module_load would compile every Warp module.
            for module in (kernels.bonds, kernels.nodes):
                wp.load_module(module, device=self.model.device)
            with wp.ScopedCapture(device=self.model.device, force_module_load=False) as capture:
                for _ in range(self.graph_steps):
                    self.step(state, state, control, dt)
            graph = self._graphs[key] = (capture.graph, state, control)
        return graph[0]

    # -- observation ------------------------------------------------------------------------

    def measure(self, state: State) -> Measurement:
        """Energies, max speed and clamp forces of ``state`` (launches a few kernels, syncs)."""
        m = self.model
        self._scratch_force.zero_()
        self._scalars.zero_()
        self._nonfinite.zero_()
        self._group_force.zero_()
        self._bond_forces(state, state, self._scratch_force, update_failure=False)
        wp.launch(kernels.group_force_sum, dim=m.node_count, inputs=[m.node_group, self._scratch_force],
                  outputs=[self._group_force], device=m.device)  # fmt: skip
        wp.launch(kernels.bond_measure, dim=m.bond_count,
                  inputs=[m.bond_nodes, m.bond_rest_length, m.bond_stiffness, 1 if m.compression else 0,
                          state.node_pos, state.bond_rest_length, state.bond_broken_step],
                  outputs=[self._bond_strain, self._scalars[1:2]], device=m.device)  # fmt: skip
        wp.launch(kernels.node_measure, dim=m.node_count, inputs=[m.node_mass, m.node_dof_locked, state.node_pos, state.node_vel],
                  outputs=[self._scalars[0:1], self._scalars[2:3], self._nonfinite], device=m.device)  # fmt: skip
        scalars = self._scalars.numpy()
        group = self._group_force.numpy()
        step = state.step_count
        if int(self._nonfinite.numpy()[0]) > 0:
            raise DivergenceError(
                f"simulation diverged: non-finite positions or velocities at step {step} "
                f"(dt = {self.last_dt_s} s; stable limit {self.stable_dt_s:.4g} s)",
                step,
            )
        if scalars[2] > self.max_speed_m_s:
            raise DivergenceError(
                f"simulation diverged: a node reached {scalars[2]:.4g} m/s (> {self.max_speed_m_s:.4g} m/s) at step {step}; "
                f"reduce dt or the loading speed (stable dt limit {self.stable_dt_s:.4g} s)",
                step,
            )
        return Measurement(
            step=step,
            time_s=state.time_s,
            kinetic_energy_J=float(scalars[0]),
            elastic_energy_J=float(scalars[1]),
            max_speed_m_s=float(scalars[2]),
            clamp_force_N={name: -group[g].astype(np.float64) for g, name in enumerate(m.clamp_names)},
            broken_bonds=int(np.count_nonzero(state.bond_broken_step.numpy() >= 0)),
        )

    def last_bond_strain(self) -> np.ndarray:
        """(B,) float32 engineering strain (d - L0)/L0 of every bond at the last :meth:`measure`."""
        return self._bond_strain.numpy().copy()
