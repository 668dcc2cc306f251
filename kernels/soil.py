"""Soil kernels: spheres with Hertz-Mindlin contact, rolling resistance and linear cohesion.

One contact law for every pair of materials (soil-soil, soil-body, soil-film), evaluated
by :func:`hertz_mindlin` with the pair's parameters (:class:`ContactPair`):

* normal: Hertz ``F = 4/3 E* sqrt(R*) d^1.5`` plus a viscous term
  ``-gamma sqrt(S_n m*) v_n`` with ``S_n = 2 E* sqrt(R* d)`` (Tsuji's form, as EDEM's and
  YADE's Hertz-Mindlin); gamma comes from the restitution coefficient by solving the
  contact's dimensionless equation (``mulchwarp.soil.damping_from_restitution``), so the
  restitution is the prescribed one at every impact speed. The total normal force is
  never attractive (the damping cannot pull); cohesion is separate.
* tangential: Mindlin's spring ``S_t = 8 G* sqrt(R* d)`` on the tangential displacement
  kept per contact across steps (rotated into the current tangent plane each step), the
  same viscous term with S_t, and Coulomb's limit ``|F_t| <= mu F_n`` (sliding caps the
  spring).
* rolling resistance: elastic-plastic spring (EPSD, Ai et al. 2011, as LIGGGHTS'
  ``epsd2``): a torque spring ``k_r = S_t R*^2`` on the relative rolling angle, capped at
  ``mu_r R* F_n`` (F_n the elastic normal force); while rolling it is the constant torque
  ``mu_r R* F_n`` against the rolling direction.
* cohesion (optional): EDEM's linear cohesion, an attraction ``k_c A`` with the Hertz
  contact area ``A = pi R* d`` and the energy density k_c [J/m^3], while in contact.

Neighbours: a Verlet list per particle (capacity ``slots``; ``-1`` ends it), built from a
``wp.HashGrid`` with a skin distance (``build_neighbours``) and reused until a particle
could have moved half the skin; the contact history lives in the list and is carried
over to the new list by matching the neighbour's index. Each pair is evaluated by both
of its particles (a gather: no atomics, deterministic); each keeps its own copy of the
history, mirror images of each other. A fixed particle evaluates none of its pairs (its
force would be thrown away). The particle pairs (:func:`soil_pair_forces`, which writes
only each particle's own entries, so two ranges of particles may run on two threads) come
before the bodies and the film (:func:`soil_forces`).

Units: positions [m], velocities [m/s], angular velocities [rad/s], forces [N], torques
[N m], masses [kg], time [s].
"""

import math

import warp as wp

from .contact import body_masked_out, box_gap_sq, closest_on_triangle, contact_geometry, facet_intact, outside_box, to_body
from .nodes import cundall_damped

wp.set_module_options({"enable_backward": False})

# float64 constants: a quotient of literals inside a kernel, wp.float64(4.0 / 3.0), is folded in float32 (3e-8 off)
FOUR_THIRDS = wp.constant(wp.float64(4.0 / 3.0))


@wp.struct
class ContactPair:
    """Hertz-Mindlin parameters of one pair of materials."""

    e_star: wp.float64  # effective Young's modulus E* [Pa]
    g_star: wp.float64  # effective shear modulus G* [Pa]
    damping: wp.float64  # gamma: the viscous coefficient from the restitution [-]
    friction: wp.float64  # Coulomb mu [-]
    rolling: wp.float64  # rolling resistance mu_r [-]
    cohesion: wp.float64  # linear cohesion energy density k_c [J/m^3]
    shear_damping_scale: wp.float64  # sqrt(S_t / S_n) = 2 sqrt(G* / E*): the tangential viscous term's share [-]


def contact_pair(e_star_Pa: float, g_star_Pa: float, damping: float, friction: float, rolling: float, cohesion_J_m3: float) -> ContactPair:
    """A :class:`ContactPair` of these parameters, with its derived ``shear_damping_scale``."""
    s = ContactPair()
    s.e_star, s.g_star, s.damping = float(e_star_Pa), float(g_star_Pa), float(damping)
    s.friction, s.rolling, s.cohesion = float(friction), float(rolling), float(cohesion_J_m3)
    # math.sqrt is correctly rounded everywhere (a ** 0.5 is the C library's pow, which is not: 0.08 % of ratios differ)
    s.shear_damping_scale = 2.0 * math.sqrt(float(g_star_Pa) / float(e_star_Pa)) if e_star_Pa > 0 else 0.0
    return s


@wp.struct
class Bodies:
    """The kinematic bodies, as the soil sees them (poses from the state)."""

    count: wp.int32
    kind: wp.array(dtype=wp.int32)
    watertight_reach: wp.array(dtype=wp.float64)
    mesh: wp.array(dtype=wp.uint64)
    plane_normal: wp.array(dtype=wp.vec3d)
    sphere_radius: wp.array(dtype=wp.float64)
    pivot0: wp.array(dtype=wp.vec3d)
    center0: wp.array(dtype=wp.vec3d)
    bound_radius: wp.array(dtype=wp.float64)
    half_extent: wp.array(dtype=wp.vec3d)
    velocity: wp.array(dtype=wp.vec3d)
    omega: wp.array(dtype=wp.vec3d)
    pivot: wp.array(dtype=wp.vec3d)
    rotation: wp.array(dtype=wp.mat33d)
    pivot_prev: wp.array(dtype=wp.vec3d)
    rotation_prev: wp.array(dtype=wp.mat33d)


@wp.func
def tangent_part(h: wp.vec3d, n: wp.vec3d) -> wp.vec3d:
    """h turned into the plane normal to n, keeping its length (the history of a contact whose normal turned).

    One square root, of the ratio of the squared lengths; a zero history (a fresh contact, no rolling resistance)
    returns at once."""
    zero = wp.float64(0.0)
    hh = wp.dot(h, h)
    if hh == zero:
        return wp.vec3d(zero, zero, zero)
    t = h - n * wp.dot(h, n)
    tt = wp.dot(t, t)
    if tt > zero:
        return t * wp.sqrt(hh / tt)
    return wp.vec3d(zero, zero, zero)


@wp.func
def hertz_mindlin(
    overlap: wp.float64,
    n: wp.vec3d,
    v_rel: wp.vec3d,
    w_rel: wp.vec3d,
    r_eff: wp.float64,
    m_eff: wp.float64,
    pair: ContactPair,
    hist_t: wp.vec3d,
    hist_r: wp.vec3d,
    dt: wp.float64,
):
    """Contact force on particle i and rolling torque on it, and the updated histories.

    ``n``: unit normal towards i; ``v_rel``: velocity of i's contact point relative to the
    other's; ``w_rel``: angular velocity of i relative to the other; ``hist_t``: tangential
    displacement [m]; ``hist_r``: rolling-spring torque [N m]. Returns (force [N], rolling
    torque [N m], hist_t, hist_r, elastic normal force [N]).
    """
    zero = wp.float64(0.0)
    sq = wp.sqrt(r_eff * overlap)
    s_n = wp.float64(2.0) * pair.e_star * sq
    s_t = wp.float64(8.0) * pair.g_star * sq
    fn_el = FOUR_THIRDS * pair.e_star * sq * overlap
    vn = wp.dot(v_rel, n)
    damp_n = pair.damping * wp.sqrt(s_n * m_eff)  # gamma sqrt(S_n m*); the tangential one is sqrt(S_t / S_n) of it
    fn = wp.max(fn_el - damp_n * vn, zero)
    f_coh = pair.cohesion * wp.float64(3.141592653589793) * r_eff * overlap
    # tangential: Mindlin spring on the accumulated slip, viscous term, Coulomb cap (lengths compared squared: a
    # square root only where a force is capped)
    vt = v_rel - n * vn
    ht = tangent_part(hist_t, n) + vt * dt
    f_spring = ht * (-s_t)
    ft = f_spring - vt * (damp_n * pair.shear_damping_scale)
    limit = pair.friction * fn
    limit_sq = limit * limit
    ls_sq = wp.dot(f_spring, f_spring)
    if ls_sq > limit_sq:
        # sliding: the spring is held at the Coulomb limit, no viscous term
        ht = ht * (limit / wp.sqrt(ls_sq))
        ft = ht * (-s_t)
    else:
        lf_sq = wp.dot(ft, ft)
        if lf_sq > limit_sq:
            ft = ft * (limit / wp.sqrt(lf_sq))
    # rolling: elastic-plastic torque spring k_r = S_t R*^2, capped at mu_r R* F_n
    wr = w_rel - n * wp.dot(w_rel, n)
    hr = tangent_part(hist_r, n) - wr * (s_t * r_eff * r_eff * dt)
    m_lim = pair.rolling * r_eff * fn_el
    lr_sq = wp.dot(hr, hr)
    if lr_sq > m_lim * m_lim:
        hr = hr * (m_lim / wp.sqrt(lr_sq))
    return n * (fn - f_coh) + ft, hr, ht, hr, fn_el


@wp.kernel
def soil_points_f32(pos: wp.array(dtype=wp.vec3d), points: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    p = pos[i]
    points[i] = wp.vec3(wp.float32(p[0]), wp.float32(p[1]), wp.float32(p[2]))


@wp.kernel
def build_neighbours(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    pos: wp.array(dtype=wp.vec3d),
    radius: wp.array(dtype=wp.float64),
    r_max: wp.float64,
    skin: wp.float64,
    slots: wp.int32,
    old_slots: wp.int32,
    old_nbr: wp.array(dtype=wp.int32),
    old_hist_t: wp.array(dtype=wp.vec3d),
    old_hist_r: wp.array(dtype=wp.vec3d),
    # out
    nbr: wp.array(dtype=wp.int32),
    hist_t: wp.array(dtype=wp.vec3d),
    hist_r: wp.array(dtype=wp.vec3d),
    count: wp.array(dtype=wp.int32),
):
    """Over particles: the list of particles within r_i + r_j + skin (from the hash grid), histories carried over."""
    i = wp.tid()
    xi = pos[i]
    ri = radius[i]
    p = points[i]
    q = wp.hash_grid_query(grid, p, wp.float32(ri + r_max + skin) * wp.float32(1.0001) + wp.float32(1e-9))
    j = int(0)
    n = int(0)
    while wp.hash_grid_query_next(q, j):
        if j != i:
            if wp.length(pos[j] - xi) < ri + radius[j] + skin:
                if n < slots:
                    s = i * slots + n
                    nbr[s] = j
                    ht = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))
                    hr = ht
                    for k in range(old_slots):
                        o = i * old_slots + k
                        oj = old_nbr[o]
                        if oj < 0:
                            break
                        if oj == j:
                            ht = old_hist_t[o]
                            hr = old_hist_r[o]
                            break
                    hist_t[s] = ht
                    hist_r[s] = hr
                n += 1
    for k in range(n, slots):
        nbr[i * slots + k] = -1
        hist_t[i * slots + k] = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))
        hist_r[i * slots + k] = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))
    count[i] = n


@wp.kernel
def build_film_candidates(
    film_mesh: wp.uint64,
    facets: wp.array(dtype=wp.vec3i),
    node_pos: wp.array(dtype=wp.vec3d),
    node_radius: wp.float64,
    pos: wp.array(dtype=wp.vec3d),
    radius: wp.array(dtype=wp.float64),
    skin: wp.float64,
    slots: wp.int32,
    # out
    cand: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
):
    """Over particles: the film facets within r_i + r_node + skin (from the film's BVH, just refitted)."""
    i = wp.tid()
    xi = pos[i]
    reach = radius[i] + node_radius + skin
    lo = wp.vec3(wp.float32(xi[0] - reach), wp.float32(xi[1] - reach), wp.float32(xi[2] - reach))
    hi = wp.vec3(wp.float32(xi[0] + reach), wp.float32(xi[1] + reach), wp.float32(xi[2] + reach))
    q = wp.mesh_query_aabb(film_mesh, lo, hi)
    f = int(0)
    n = int(0)
    while wp.mesh_query_aabb_next(q, f):
        tri = facets[f]
        a = node_pos[tri[0]]
        b = node_pos[tri[1]]
        c = node_pos[tri[2]]
        w = closest_on_triangle(xi, a, b, c)
        cp = a * w[0] + b * w[1] + c * w[2]
        if wp.length(xi - cp) < reach:
            if n < slots:
                cand[i * slots + n] = f
            n += 1
    for k in range(n, slots):
        cand[i * slots + k] = -1
    count[i] = n


@wp.kernel
def soil_pair_forces(
    first: wp.int32,
    mode: wp.int32,
    dt: wp.float64,
    radius: wp.array(dtype=wp.float64),
    mass: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    pos: wp.array(dtype=wp.vec3d),
    vel: wp.array(dtype=wp.vec3d),
    omega: wp.array(dtype=wp.vec3d),
    slots: wp.int32,
    nbr: wp.array(dtype=wp.int32),
    hist_t_in: wp.array(dtype=wp.vec3d),
    hist_r_in: wp.array(dtype=wp.vec3d),
    soil_soil: ContactPair,
    # out
    force: wp.array(dtype=wp.vec3d),
    torque: wp.array(dtype=wp.vec3d),
    pair_energy: wp.array(dtype=wp.float64),
    pair_ratio: wp.array(dtype=wp.float64),
    hist_t_out: wp.array(dtype=wp.vec3d),
    hist_r_out: wp.array(dtype=wp.vec3d),
):
    """Over particles ``first + tid``: the particle-particle contact force and torque on each (its Verlet list),
    its share of their elastic energy and its largest overlap / radius; updated histories (mode != 0).

    Writes only the particle's own entries (a gather), so disjoint ranges may run at once
    (:class:`mulchwarp.partition.SoilPairStepper`). A fixed particle's own share is not computed
    (zero: the integration ignores its force, and the free particle of each of its contacts counts
    that pair's whole energy); :func:`soil_forces` adds the body and film contacts.
    """
    i = wp.tid() + first
    zero = wp.float64(0.0)
    z3 = wp.vec3d(zero, zero, zero)
    f = z3
    t = z3
    energy = zero
    ratio = zero
    if fixed[i] != 0:
        if mode != 0:
            for k in range(slots):
                hist_t_out[i * slots + k] = z3
                hist_r_out[i * slots + k] = z3
    else:
        xi = pos[i]
        vi = vel[i]
        wi = omega[i]
        ri = radius[i]
        mi = mass[i]
        for k in range(slots):
            s = i * slots + k
            j = nbr[s]
            if j < 0:
                break
            dx = xi - pos[j]
            rj = radius[j]
            reach = ri + rj
            dd = wp.dot(dx, dx)
            if dd < reach * reach and dd > zero:  # touching (a listed neighbour in the skin costs no square root)
                d = wp.sqrt(dd)
                overlap = reach - d
                n = dx * (wp.float64(1.0) / d)
                ai = ri - wp.float64(0.5) * overlap
                aj = rj - wp.float64(0.5) * overlap
                wj = omega[j]
                v_rel = vi - vel[j] - wp.cross(wi, n) * ai - wp.cross(wj, n) * aj
                mj = mass[j]
                fc, tr, ht, hr, fe = hertz_mindlin(overlap, n, v_rel, wi - wj, ri * rj / reach, mi * mj / (mi + mj), soil_soil,
                                                   hist_t_in[s], hist_r_in[s], dt)  # fmt: skip
                f += fc
                t += wp.cross(n * (-ai), fc) + tr
                if fixed[j] != 0:
                    energy += wp.float64(0.4) * fe * overlap  # the whole pair's 2/5 F d (the fixed one does not count it)
                else:
                    energy += wp.float64(0.2) * fe * overlap  # half of each pair's 2/5 F d (both particles count it)
                ratio = wp.max(ratio, overlap / wp.min(ri, rj))
                if mode != 0:
                    hist_t_out[s] = ht
                    hist_r_out[s] = hr
            elif mode != 0:
                hist_t_out[s] = z3
                hist_r_out[s] = z3
    force[i] = f
    torque[i] = t
    pair_energy[i] = energy
    pair_ratio[i] = ratio


@wp.func
def listed_particle(use_list: wp.int32, particle_list: wp.array(dtype=wp.int32), list_count: wp.array(dtype=wp.int32), tid: wp.int32) -> wp.int32:
    """The particle of thread ``tid``: itself, or (``use_list``) the tid-th of the list; -1 past the list's end."""
    if use_list == 0:
        return tid
    if tid >= list_count[0]:
        return -1
    return particle_list[tid]


@wp.kernel
def soil_forces(
    # over the particles listed (use_list != 0: the first list_count[0] of ``particle_list``) or over all of them
    use_list: wp.int32,
    particle_list: wp.array(dtype=wp.int32),
    list_count: wp.array(dtype=wp.int32),
    mode: wp.int32,
    dt: wp.float64,
    # which contacts: bit 0 the bodies (and the pairs' energy and ratio), bit 1 the film; and the weight of the film
    # contacts' reaction on the particle (1 / n when the film takes n sub-steps of dt per step of the particles)
    parts: wp.int32,
    film_weight: wp.float64,
    # particles (model)
    radius: wp.array(dtype=wp.float64),
    mass: wp.array(dtype=wp.float64),
    # particles (state in)
    pos: wp.array(dtype=wp.vec3d),
    vel: wp.array(dtype=wp.vec3d),
    omega: wp.array(dtype=wp.vec3d),
    # from soil_pair_forces (this step)
    pair_energy: wp.array(dtype=wp.float64),
    pair_ratio: wp.array(dtype=wp.float64),
    # bodies
    bodies: Bodies,
    soil_body: ContactPair,
    body_hist_t_in: wp.array2d(dtype=wp.vec3d),
    body_hist_r_in: wp.array2d(dtype=wp.vec3d),
    # film
    film_slots: wp.int32,
    film_cand: wp.array(dtype=wp.int32),
    facets: wp.array(dtype=wp.vec3i),
    facet_bonds: wp.array(dtype=wp.vec3i),
    bond_broken_step: wp.array(dtype=wp.int64),
    node_pos: wp.array(dtype=wp.vec3d),
    node_vel: wp.array(dtype=wp.vec3d),
    node_mass: wp.array(dtype=wp.float64),
    node_radius: wp.float64,
    soil_film: ContactPair,
    film_hist_t_in: wp.array(dtype=wp.vec3d),
    film_hist_r_in: wp.array(dtype=wp.vec3d),
    # film_into != 0 (the film alone, beside the pairs on another thread): each particle's film force and torque
    # increments of this sub-step go to slot film_into - 1 of film_df / film_dtq ([slot * count + i]), and
    # film_touch says whether there is one, instead of onto force and torque (soil_add_film_contacts adds them)
    film_into: wp.int32,
    film_df: wp.array(dtype=wp.vec3d),
    film_dtq: wp.array(dtype=wp.vec3d),
    film_touch: wp.array(dtype=wp.int32),
    # out (force and torque: in, from soil_pair_forces, and out)
    force: wp.array(dtype=wp.vec3d),
    torque: wp.array(dtype=wp.vec3d),
    body_hist_t_out: wp.array2d(dtype=wp.vec3d),
    body_hist_r_out: wp.array2d(dtype=wp.vec3d),
    film_hist_t_out: wp.array(dtype=wp.vec3d),
    film_hist_r_out: wp.array(dtype=wp.vec3d),
    node_force: wp.array(dtype=wp.vec3d),
    node_contact_mass: wp.array(dtype=wp.float64),
    body_impulse: wp.array(dtype=wp.vec3d),
    body_angular_impulse: wp.array(dtype=wp.vec3d),
    stats: wp.array(dtype=wp.float64),
    # per particle, bit b set: test body b (b < BODY_MASK_BITS; the others always); a plane's bit is clear while the particle is far
    # from it. hist_in_place != 0: the body histories are read and written in place (a far particle's is zero already)
    body_mask: wp.array(dtype=wp.int32),
    hist_in_place: wp.int32,
):
    """Over particles, after :func:`soil_pair_forces`: adds the body and film contacts to each particle's
    force and torque, the reactions on film nodes (added to node_force) and on bodies (impulses added),
    updated histories (mode != 0).

    ``node_contact_mass`` (mode != 0): each film contact adds w (k dt^2 + 2 c dt) [kg] to each of its
    facet's nodes (w its barycentric weight; k, c the contact's normal or tangential stiffness and
    damping, whichever direction needs more), which :func:`mulchwarp.kernels.nodes.node_integrate`
    turns into the node's stable mass.

    ``stats``: [0] largest overlap / radius against a body, [1] against the film, [2] between
    particles, since the last reset; in mode 0 only: [3] elastic energy of the normal springs [J],
    [4:7] the soil's total force on the film [N], [7] the sum of the normal forces on the film [N].
    """
    i = listed_particle(use_list, particle_list, list_count, wp.tid())
    if i < 0:
        return
    zero = wp.float64(0.0)
    z3 = wp.vec3d(zero, zero, zero)
    xi = pos[i]
    vi = vel[i]
    wi = omega[i]
    ri = radius[i]
    mi = mass[i]
    f = z3
    t = z3
    if film_into == 0:  # (with film_into, another thread may be writing them: soil_pair_forces)
        f = force[i]
        t = torque[i]
    energy = zero
    if parts & 1:
        energy = pair_energy[i]
        if pair_ratio[i] > zero:
            wp.atomic_max(stats, 2, pair_ratio[i])
    # bodies (kinematic)
    tested = body_mask[i]
    for b in range(bodies.count * (parts & 1)):
        if body_masked_out(tested, b):  # a plane out of reach (SoilForces.prepare): no contact, a zero history
            if mode != 0 and hist_in_place == 0:
                body_hist_t_out[i, b] = z3
                body_hist_r_out[i, b] = z3
            continue
        if bodies.kind[b] != 1:  # not a plane: skip bodies whose box is out of reach (no mesh query)
            yb = to_body(xi, bodies.pivot[b], bodies.rotation[b], bodies.pivot0[b]) - bodies.center0[b]
            if outside_box(yb, bodies.half_extent[b], ri + wp.length(vi) * dt):
                if mode != 0:
                    body_hist_t_out[i, b] = z3
                    body_hist_r_out[i, b] = z3
                continue
        # a closed mesh is queried only as far as a particle can be inside it (its walls are thicker than the
        # particle's step): a short BVH query, not one across the whole body
        reach_b = wp.min(bodies.watertight_reach[b], wp.float64(4.0) * ri + wp.length(vi) * dt)
        g = contact_geometry(bodies.kind[b], reach_b, bodies.mesh[b], bodies.plane_normal[b],
                             bodies.sphere_radius[b], bodies.center0[b], bodies.half_extent[b], bodies.pivot[b], bodies.rotation[b], bodies.pivot_prev[b],
                             bodies.rotation_prev[b], bodies.pivot0[b], xi, xi - vi * dt, ri)  # fmt: skip
        overlap_b = g[3]
        if overlap_b > zero:
            n = wp.vec3d(g[0], g[1], g[2])
            cp = xi - n * (ri - overlap_b)  # the contact point, on the body's surface
            vb = bodies.velocity[b] + wp.cross(bodies.omega[b], cp - bodies.pivot[b])
            ai = ri - overlap_b
            v_rel = vi - wp.cross(wi, n) * ai - vb
            r_eff = ri
            if bodies.kind[b] == 2:  # a sphere is curved: R* = r R / (r + R)
                r_eff = ri * bodies.sphere_radius[b] / (ri + bodies.sphere_radius[b])
            fc, tr, ht, hr, fe = hertz_mindlin(overlap_b, n, v_rel, wi - bodies.omega[b], r_eff, mi, soil_body,
                                               body_hist_t_in[i, b], body_hist_r_in[i, b], dt)  # fmt: skip
            f += fc
            t += wp.cross(n * (-ai), fc) + tr
            energy += wp.float64(0.4) * fe * overlap_b
            wp.atomic_max(stats, 0, overlap_b / ri)
            if mode != 0:
                body_hist_t_out[i, b] = ht
                body_hist_r_out[i, b] = hr
                wp.atomic_add(body_impulse, b, fc * (-dt))
                wp.atomic_add(body_angular_impulse, b, (wp.cross(cp - bodies.pivot[b], -fc) - tr) * dt)
        elif mode != 0:
            body_hist_t_out[i, b] = z3
            body_hist_r_out[i, b] = z3
    if (parts & 2) == 0:
        force[i] = f
        torque[i] = t
        if mode == 0:
            wp.atomic_add(stats, 3, energy)
        return
    # film: the closest intact facet among the candidates that is near enough to touch (a farther one makes no
    # contact, so the search starts at the touching distance r_i + r_node). A facet whose box is farther than the
    # closest so far (with a margin of 1e-9 of it, far above rounding) cannot be closer: it is skipped before its
    # closest point, and the facet found is the same, bit for bit (most candidates are in the skin, not touching)
    best = int(-1)
    best_d = ri + node_radius
    best_w = z3
    for k in range(film_slots):
        fid = film_cand[i * film_slots + k]
        if fid < 0:
            break
        tri = facets[fid]
        a = node_pos[tri[0]]
        bb = node_pos[tri[1]]
        c = node_pos[tri[2]]
        if box_gap_sq(xi, a, bb, c) > best_d * best_d * wp.float64(1.000000002):
            continue
        if facet_intact(facet_bonds, bond_broken_step, fid):
            w = closest_on_triangle(xi, a, bb, c)
            cp = a * w[0] + bb * w[1] + c * w[2]
            dd = wp.length(xi - cp)
            if dd < best_d:
                best_d = dd
                best = fid
                best_w = w
    touching = int(0)
    if best >= 0:
        overlap_f = ri + node_radius - best_d
        if overlap_f > zero and best_d > zero:
            touching = 1
            tri = facets[best]
            cp = node_pos[tri[0]] * best_w[0] + node_pos[tri[1]] * best_w[1] + node_pos[tri[2]] * best_w[2]
            n = (xi - cp) / best_d
            vf = node_vel[tri[0]] * best_w[0] + node_vel[tri[1]] * best_w[1] + node_vel[tri[2]] * best_w[2]
            mf = node_mass[tri[0]] * best_w[0] + node_mass[tri[1]] * best_w[1] + node_mass[tri[2]] * best_w[2]
            ai = ri - overlap_f
            v_rel = vi - wp.cross(wi, n) * ai - vf
            fc, tr, ht, hr, fe = hertz_mindlin(overlap_f, n, v_rel, wi, ri, mi * mf / (mi + mf), soil_film, film_hist_t_in[i],
                                               film_hist_r_in[i], dt)  # fmt: skip
            df = fc * film_weight
            dtq = (wp.cross(n * (-ai), fc) + tr) * film_weight
            if film_into != 0:
                film_df[(film_into - 1) * pos.shape[0] + i] = df
                film_dtq[(film_into - 1) * pos.shape[0] + i] = dtq
            f += df
            t += dtq
            energy += wp.float64(0.4) * fe * overlap_f
            wp.atomic_max(stats, 1, overlap_f / ri)
            for c3 in range(3):
                wp.atomic_add(node_force, tri[c3], fc * (-best_w[c3]))
            if mode != 0:
                m_pair = mi * mf / (mi + mf)
                sq = wp.sqrt(ri * overlap_f)
                s_n = wp.float64(2.0) * soil_film.e_star * sq
                s_t = wp.float64(8.0) * soil_film.g_star * sq
                need_n = s_n * dt * dt + wp.float64(2.0) * soil_film.damping * wp.sqrt(s_n * m_pair) * dt
                need_t = s_t * dt * dt + wp.float64(2.0) * soil_film.damping * wp.sqrt(s_t * m_pair) * dt
                need = wp.max(need_n, need_t)
                for c3 in range(3):
                    wp.atomic_add(node_contact_mass, tri[c3], need * wp.max(best_w[c3], wp.float64(0.0)))
            if mode == 0:
                for c3 in range(3):
                    wp.atomic_add(stats, 4 + c3, -fc[c3])
                wp.atomic_add(stats, 7, wp.abs(wp.dot(fc, n)))
            if mode != 0:
                film_hist_t_out[i] = ht
                film_hist_r_out[i] = hr
    if touching == 0 and mode != 0:
        film_hist_t_out[i] = z3
        film_hist_r_out[i] = z3
    if film_into != 0:
        film_touch[(film_into - 1) * pos.shape[0] + i] = touching
        return
    force[i] = f
    torque[i] = t
    if mode == 0:
        wp.atomic_add(stats, 3, energy)


@wp.kernel
def soil_add_film_contacts(
    use_list: wp.int32,
    particle_list: wp.array(dtype=wp.int32),
    list_count: wp.array(dtype=wp.int32),
    substeps: wp.int32,
    film_df: wp.array(dtype=wp.vec3d),
    film_dtq: wp.array(dtype=wp.vec3d),
    film_touch: wp.array(dtype=wp.int32),
    force: wp.array(dtype=wp.vec3d),
    torque: wp.array(dtype=wp.vec3d),
):
    """Over the particles (listed, as :func:`soil_forces` ran over them): add the film contacts' increments that
    :func:`soil_forces` kept in its ``film_into`` slots, sub-step by sub-step, to the force and torque: the same
    additions in the same order as when each sub-step added its own."""
    i = listed_particle(use_list, particle_list, list_count, wp.tid())
    if i < 0:
        return
    p = force.shape[0]
    f = force[i]
    t = torque[i]
    for k in range(substeps):
        if film_touch[k * p + i] != 0:
            f += film_df[k * p + i]
            t += film_dtq[k * p + i]
    force[i] = f
    torque[i] = t


@wp.kernel
def soil_integrate(
    dt: wp.float64,
    gravity: wp.vec3d,
    damping: wp.float64,
    radius: wp.array(dtype=wp.float64),
    inv_mass: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    force: wp.array(dtype=wp.vec3d),
    torque: wp.array(dtype=wp.vec3d),
    pos_in: wp.array(dtype=wp.vec3d),
    vel_in: wp.array(dtype=wp.vec3d),
    omega_in: wp.array(dtype=wp.vec3d),
    advance_clock: wp.int32,
    sim_step_in: wp.array(dtype=wp.int64),
    sim_time_in: wp.array(dtype=wp.float64),
    pos_out: wp.array(dtype=wp.vec3d),
    vel_out: wp.array(dtype=wp.vec3d),
    omega_out: wp.array(dtype=wp.vec3d),
    sim_step_out: wp.array(dtype=wp.int64),
    sim_time_out: wp.array(dtype=wp.float64),
):
    """Semi-implicit Euler of one sphere (translation and rotation, I = 2/5 m r^2); a fixed particle keeps still.

    ``damping``: Cundall local damping of the total force (gravity included) and torque, per
    component (as YADE's NewtonIntegrator; 0 for physical runs, ~0.2-0.3 to settle a bed fast).
    ``advance_clock``: the soil advances the step counter and clock (a model without film nodes).
    """
    i = wp.tid()
    if advance_clock != 0 and i == 0:
        sim_step_out[0] = sim_step_in[0] + wp.int64(1)
        sim_time_out[0] = sim_time_in[0] + dt
    if fixed[i] != 0:
        pos_out[i] = pos_in[i]
        vel_out[i] = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))
        omega_out[i] = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))
        return
    im = inv_mass[i]
    r = radius[i]
    m = wp.float64(1.0) / im
    fi = force[i] + gravity * m
    ti = torque[i]
    vi = vel_in[i]
    wi = omega_in[i]
    if damping > wp.float64(0.0):
        fi = wp.vec3d(cundall_damped(fi[0], vi[0], damping), cundall_damped(fi[1], vi[1], damping), cundall_damped(fi[2], vi[2], damping))
        ti = wp.vec3d(cundall_damped(ti[0], wi[0], damping), cundall_damped(ti[1], wi[1], damping), cundall_damped(ti[2], wi[2], damping))
    v = vi + fi * (im * dt)
    w = wi + ti * (im * wp.float64(2.5) / (r * r) * dt)
    vel_out[i] = v
    omega_out[i] = w
    pos_out[i] = pos_in[i] + v * dt


@wp.kernel
def soil_measure(
    mass: wp.array(dtype=wp.float64),
    radius: wp.array(dtype=wp.float64),
    vel: wp.array(dtype=wp.vec3d),
    omega: wp.array(dtype=wp.vec3d),
    pos: wp.array(dtype=wp.vec3d),
    out: wp.array(dtype=wp.float64),
):
    """[0] kinetic energy (translation + rotation) [J], [1] largest speed [m/s], [2] non-finite count."""
    i = wp.tid()
    v = vel[i]
    w = omega[i]
    m = mass[i]
    r = radius[i]
    wp.atomic_add(out, 0, wp.float64(0.5) * m * wp.dot(v, v) + wp.float64(0.2) * m * r * r * wp.dot(w, w))
    wp.atomic_max(out, 1, wp.length(v))
    x = pos[i]
    if not (wp.isfinite(x[0]) and wp.isfinite(x[1]) and wp.isfinite(x[2]) and wp.isfinite(v[0]) and wp.isfinite(v[1]) and wp.isfinite(v[2])):
        wp.atomic_add(out, 2, wp.float64(1.0))
