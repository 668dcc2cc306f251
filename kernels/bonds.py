"""Capsule-spring bond kernels: axial forces, failure masks, measurements.

A bond joins two nodes (the paper's cylinder, a capsule of radius thickness/2).
It carries an axial force only (no moments, no friction), Eq. (1) of the paper:

    F = k_n (d - d_eq) n        (tension-only by default: zero for d <= d_eq)

and fails for good once the tensile force exceeds F_max (Eq. 2).

``update_failure`` modes: 0 = measure only (no failure update, nothing but
``node_force`` written), 1 = update, writing the ``_out`` arrays from the
``_in`` arrays, 2 = update in place (``_in`` and ``_out`` are the same arrays,
so unchanged entries are not rewritten).

Failure mask convention: ``bond_broken_step[b] = -1`` while bond ``b`` is
intact, and the solver step index at which it broke afterwards. A broken bond
contributes exactly zero force, for ever.

Units: positions [m], lengths [m], stiffness [N/m], forces [N], energy [J].
"""

import warp as wp

# Forward only: no adjoints are needed, and skipping them halves the compile time.
wp.set_module_options({"enable_backward": False})

# Bond law identifiers (must match mulchwarp.bondlaw).
LAW_ELASTIC = wp.constant(0)
LAW_ELASTOPLASTIC = wp.constant(1)
LAW_VISCOELASTIC = wp.constant(2)


@wp.func
def bond_carries_load(stretch: wp.float64, compression: wp.int32) -> wp.bool:
    """True when a bond with this stretch [m] transmits force."""
    return stretch > wp.float64(0.0) or compression != 0


@wp.func
def scatter_bond_force(
    node_force: wp.array(dtype=wp.vec3d),
    i: wp.int32,
    j: wp.int32,
    delta: wp.vec3d,
    length: wp.float64,
    force_N: wp.float64,
):
    """Add the axial force of magnitude ``force_N`` (tension > 0) to nodes i and j."""
    fv = delta * (force_N / length)
    wp.atomic_add(node_force, i, fv)
    wp.atomic_sub(node_force, j, fv)


@wp.func
def backbone_force(
    length: wp.float64,
    length0: wp.float64,
    k: wp.float64,
    f_y: wp.float64,
    hard: wp.float64,
    table: wp.array(dtype=wp.vec2d),
    table_size: wp.int32,
) -> wp.float64:
    """Force [N] of the monotonic (backbone) curve of an elastoplastic bond at this length, past yield.

    Linear hardening: F_y + H (d - L0 - F_y/k). With a table of points (x, y) in units
    of the yield stretch and the yield force (x = (d - L0) / (F_y/k), y = F / F_y,
    starting at (1, 1), increasing x), the curve is piecewise linear through them and
    continues with the last segment's slope. Values below F_y mean "not yet yielded".
    """
    if table_size == 0:
        return f_y + hard * (length - length0 - f_y / k)
    x = (length - length0) * k / f_y
    if x < wp.float64(1.0):
        return f_y * x
    seg = wp.int32(0)
    for i in range(table_size - 1):
        if x >= table[i][0]:
            seg = i
    if seg > table_size - 2:
        seg = table_size - 2
    p0 = table[seg]
    p1 = table[seg + 1]
    return f_y * (p0[1] + (x - p0[0]) * (p1[1] - p0[1]) / (p1[0] - p0[0]))


@wp.func
def fail_or_apply(
    b: wp.int32,
    failed: wp.bool,
    update_failure: wp.int32,
    force_N: wp.float64,
    sim_step: wp.array(dtype=wp.int32),
    bond_broken_step_out: wp.array(dtype=wp.int32),
    bond_failure_force_out: wp.array(dtype=wp.float64),
    node_force: wp.array(dtype=wp.vec3d),
    i: wp.int32,
    j: wp.int32,
    delta: wp.vec3d,
    length: wp.float64,
) -> wp.bool:
    """Record the failure of bond b (and apply no force) or apply its force; True if it failed now.

    In measure mode (update_failure = 0) nothing fails: the force is applied.
    """
    if failed and update_failure != 0:
        bond_broken_step_out[b] = sim_step[0]
        bond_failure_force_out[b] = force_N
        return True
    scatter_bond_force(node_force, i, j, delta, length, force_N)
    return False


@wp.func
def carry_failure(
    b: wp.int32,
    update_failure: wp.int32,
    bond_broken_step_in: wp.array(dtype=wp.int32),
    bond_failure_force_in: wp.array(dtype=wp.float64),
    bond_broken_step_out: wp.array(dtype=wp.int32),
    bond_failure_force_out: wp.array(dtype=wp.float64),
) -> wp.int32:
    """Copy the failure record of bond b from in to out (mode 1); return its broken step."""
    broken = bond_broken_step_in[b]
    if update_failure == 1:
        bond_broken_step_out[b] = broken
        bond_failure_force_out[b] = bond_failure_force_in[b]
    return broken


@wp.kernel
def bond_forces_elastic(
    # model
    bond_nodes: wp.array(dtype=wp.vec2i),
    bond_params: wp.array(dtype=wp.vec3d),
    compression: wp.int32,
    update_failure: wp.int32,
    # state in
    node_pos: wp.array(dtype=wp.vec3d),
    sim_step: wp.array(dtype=wp.int32),
    bond_broken_step_in: wp.array(dtype=wp.int32),
    bond_failure_force_in: wp.array(dtype=wp.float64),
    # out
    bond_broken_step_out: wp.array(dtype=wp.int32),
    bond_failure_force_out: wp.array(dtype=wp.float64),
    node_force: wp.array(dtype=wp.vec3d),
):
    """Linear-elastic brittle bond (the paper's law), launched over bonds.

    ``bond_params[b]`` = (rest length [m], stiffness [N/m], breaking force [N]), packed so
    the hot loop reads one stream instead of three.
    """
    b = wp.tid()
    broken = carry_failure(
        b, update_failure, bond_broken_step_in, bond_failure_force_in, bond_broken_step_out, bond_failure_force_out
    )
    if broken >= 0:
        return
    ij = bond_nodes[b]
    params = bond_params[b]
    delta = node_pos[ij[1]] - node_pos[ij[0]]
    length = wp.length(delta)
    stretch = length - params[0]
    if not bond_carries_load(stretch, compression) or length <= wp.float64(0.0):
        return
    force_N = params[1] * stretch
    fail_or_apply(b, force_N > params[2], update_failure, force_N, sim_step,
                  bond_broken_step_out, bond_failure_force_out, node_force, ij[0], ij[1], delta, length)  # fmt: skip


@wp.kernel
def bond_forces_elastoplastic(
    # model
    bond_nodes: wp.array(dtype=wp.vec2i),
    bond_params: wp.array(dtype=wp.vec3d),
    bond_plastic_params: wp.array(dtype=wp.vec3d),
    hardening_table: wp.array(dtype=wp.vec2d),
    table_size: wp.int32,
    compression: wp.int32,
    update_failure: wp.int32,
    # state in
    node_pos: wp.array(dtype=wp.vec3d),
    sim_step: wp.array(dtype=wp.int32),
    bond_broken_step_in: wp.array(dtype=wp.int32),
    bond_failure_force_in: wp.array(dtype=wp.float64),
    bond_rest_length_in: wp.array(dtype=wp.float64),
    # out
    bond_broken_step_out: wp.array(dtype=wp.int32),
    bond_failure_force_out: wp.array(dtype=wp.float64),
    bond_rest_length_out: wp.array(dtype=wp.float64),
    node_force: wp.array(dtype=wp.vec3d),
):
    """Elastic-plastic bond with linear hardening, launched over bonds.

    Elastic with stiffness k about the current (plastic) rest length; once the
    force exceeds the current yield force the rest length grows so that the
    force follows the backbone curve: the hardening line F = F_y + H (d - L0 - F_y/k)
    (H < k), or a multilinear table (see backbone_force).
    Unloading is elastic from the plastic rest length. The bond fails when its
    force exceeds F_max or its total strain (d - L0)/L0 exceeds the break strain.
    ``bond_params[b]`` = (initial length L0 [m], k [N/m], F_max [N]);
    ``bond_plastic_params[b]`` = (yield force F_y [N], hardening slope H [N/m], break strain).
    """
    b = wp.tid()
    broken = carry_failure(
        b, update_failure, bond_broken_step_in, bond_failure_force_in, bond_broken_step_out, bond_failure_force_out
    )
    rest = bond_rest_length_in[b]
    if update_failure == 1:
        bond_rest_length_out[b] = rest
    if broken >= 0:
        return
    ij = bond_nodes[b]
    delta = node_pos[ij[1]] - node_pos[ij[0]]
    length = wp.length(delta)
    params = bond_params[b]
    plastic = bond_plastic_params[b]
    length0 = params[0]
    k = params[1]
    stretch = length - rest
    if not bond_carries_load(stretch, compression) or length <= wp.float64(0.0):
        return
    force_N = k * stretch
    if force_N > wp.float64(0.0):
        # Force on the backbone curve at this length (the yield surface).
        f_y = plastic[0]
        f_surface = backbone_force(length, length0, k, f_y, plastic[1], hardening_table, table_size)
        if force_N > f_surface and f_surface >= f_y:
            force_N = f_surface
            rest = length - force_N / k
            if update_failure != 0:
                bond_rest_length_out[b] = rest
    failed = force_N > params[2] or (length - length0) / length0 > plastic[2]
    fail_or_apply(b, failed, update_failure, force_N, sim_step,
                  bond_broken_step_out, bond_failure_force_out, node_force, ij[0], ij[1], delta, length)  # fmt: skip


@wp.kernel
def bond_forces_viscoelastic(
    # model
    bond_nodes: wp.array(dtype=wp.vec2i),
    bond_params: wp.array(dtype=wp.vec3d),
    bond_visco_params: wp.array(dtype=wp.vec3d),
    compression: wp.int32,
    update_failure: wp.int32,
    dt: wp.float64,
    # state in
    node_pos: wp.array(dtype=wp.vec3d),
    node_vel: wp.array(dtype=wp.vec3d),
    sim_step: wp.array(dtype=wp.int32),
    bond_broken_step_in: wp.array(dtype=wp.int32),
    bond_failure_force_in: wp.array(dtype=wp.float64),
    bond_maxwell_force_in: wp.array(dtype=wp.float64),
    # out
    bond_broken_step_out: wp.array(dtype=wp.int32),
    bond_failure_force_out: wp.array(dtype=wp.float64),
    bond_maxwell_force_out: wp.array(dtype=wp.float64),
    node_force: wp.array(dtype=wp.vec3d),
):
    """Kelvin-Voigt bond (spring k || dashpot c) plus an optional Maxwell arm, over bonds.

    F = k s + c ds/dt + F_M, with the Maxwell arm (spring k_M in series with a
    dashpot of relaxation time tau = c_M / k_M) obeying dF_M/dt = k_M ds/dt - F_M / tau,
    integrated exactly over a step for constant ds/dt. s = d - d_eq is the stretch.
    Tension-only bonds carry no force (and the arm relaxes) while slack.
    ``bond_params[b]`` = (rest length [m], k [N/m], F_max [N]);
    ``bond_visco_params[b]`` = (dashpot c [N s/m], arm stiffness k_M [N/m], arm time tau [s]).
    """
    b = wp.tid()
    broken = carry_failure(
        b, update_failure, bond_broken_step_in, bond_failure_force_in, bond_broken_step_out, bond_failure_force_out
    )
    f_maxwell = bond_maxwell_force_in[b]
    if broken >= 0:
        if update_failure == 1:
            bond_maxwell_force_out[b] = wp.float64(0.0)
        return
    ij = bond_nodes[b]
    delta = node_pos[ij[1]] - node_pos[ij[0]]
    length = wp.length(delta)
    if length <= wp.float64(0.0):
        return
    params = bond_params[b]
    visco = bond_visco_params[b]
    direction = delta / length
    stretch_rate = wp.dot(node_vel[ij[1]] - node_vel[ij[0]], direction)
    stretch = length - params[0]
    tau = visco[2]
    if tau > wp.float64(0.0):
        decay = wp.exp(-dt / tau)
        f_maxwell = f_maxwell * decay + visco[1] * stretch_rate * tau * (wp.float64(1.0) - decay)
    if not bond_carries_load(stretch, compression):
        f_maxwell = wp.float64(0.0)
        if update_failure != 0:
            bond_maxwell_force_out[b] = f_maxwell
        return
    force_N = params[1] * stretch + visco[0] * stretch_rate + f_maxwell
    if compression == 0 and force_N < wp.float64(0.0):
        force_N = wp.float64(0.0)
    if update_failure != 0:
        bond_maxwell_force_out[b] = f_maxwell
    if fail_or_apply(b, force_N > params[2], update_failure, force_N, sim_step,
                     bond_broken_step_out, bond_failure_force_out, node_force, ij[0], ij[1], delta, length):  # fmt: skip
        bond_maxwell_force_out[b] = wp.float64(0.0)


@wp.kernel
def bond_measure(
    # model
    bond_nodes: wp.array(dtype=wp.vec2i),
    bond_initial_length: wp.array(dtype=wp.float64),
    bond_stiffness: wp.array(dtype=wp.float64),
    compression: wp.int32,
    # state in
    node_pos: wp.array(dtype=wp.vec3d),
    bond_rest_length: wp.array(dtype=wp.float64),
    bond_broken_step: wp.array(dtype=wp.int32),
    # out
    bond_strain: wp.array(dtype=wp.float32),
    elastic_energy_J: wp.array(dtype=wp.float64),
):
    """Engineering strain of every bond and the elastic energy of intact ones, over bonds."""
    b = wp.tid()
    ij = bond_nodes[b]
    length = wp.length(node_pos[ij[1]] - node_pos[ij[0]])
    bond_strain[b] = wp.float32((length - bond_initial_length[b]) / bond_initial_length[b])
    if bond_broken_step[b] >= 0:
        return
    stretch = length - bond_rest_length[b]
    if bond_carries_load(stretch, compression):
        wp.atomic_add(elastic_energy_J, 0, wp.float64(0.5) * bond_stiffness[b] * stretch * stretch)
