"""Static small-strain stiffness of a clamped lattice (sparse linear solve).

This is the numerical counterpart of the closed forms in :mod:`mulchwarp.material`:
it includes the clamps (which block the lateral contraction near the ends) and
the actual node layout. For tension-only bonds the small-strain problem is the
minimum of a convex energy in which bonds that would shorten carry nothing; it
is solved with L-BFGS (the slack lattice has floppy lateral modes, so a Newton
active-set iteration converges poorly).
"""

from __future__ import annotations

import numpy as np

from .errors import InputError


def assemble_stiffness(node_pos_m: np.ndarray, bond_nodes: np.ndarray, bond_stiffness_N_m: np.ndarray, dims: int = 2):
    """Small-strain stiffness matrix (``dims`` DOF per node) of axial springs, scipy CSR [N/m]."""
    from scipy.sparse import coo_matrix

    i, j = bond_nodes[:, 0], bond_nodes[:, 1]
    d = node_pos_m[j, :dims] - node_pos_m[i, :dims]
    n = d / np.linalg.norm(d, axis=1)[:, None]
    blocks = bond_stiffness_N_m[:, None, None] * n[:, :, None] * n[:, None, :]
    rows, cols, vals = [], [], []
    for a in range(dims):
        for b in range(dims):
            kab = blocks[:, a, b]
            for (p, q, s) in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
                rows.append(dims * p + a)
                cols.append(dims * q + b)
                vals.append(s * kab)
    ndof = dims * node_pos_m.shape[0]
    return coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(ndof, ndof)).tocsr()


def static_pull_stiffness(
    node_pos_m: np.ndarray,
    bond_nodes: np.ndarray,
    bond_stiffness_N_m: np.ndarray,
    fixed_nodes: np.ndarray,
    pulled_nodes: np.ndarray,
    axis: int = 0,
    compression: bool = True,
    max_iterations: int = 20000,
) -> dict:
    """Force per unit displacement [N/m] of pulling ``pulled_nodes`` along ``axis`` (in-plane, small strain).

    Both node sets are clamped in-plane (the pulled set moves along ``axis`` only).
    Returns ``{"stiffness_N_per_m", "slack_bonds", "iterations", "displacement"}``.
    """
    from scipy.sparse.linalg import spsolve

    if axis not in (0, 1):
        raise InputError(f"axis must be 0 (x) or 1 (y) for the in-plane solve, got {axis!r}")
    dims = 2
    n = node_pos_m.shape[0]
    k_all = np.asarray(bond_stiffness_N_m, dtype=float)
    prescribed = np.zeros(dims * n, dtype=bool)
    value = np.zeros(dims * n)
    for nodes in (fixed_nodes, pulled_nodes):
        for a in range(dims):
            prescribed[dims * np.asarray(nodes) + a] = True
    value[dims * np.asarray(pulled_nodes) + axis] = 1.0  # unit displacement
    free = ~prescribed
    d = node_pos_m[bond_nodes[:, 1], :dims] - node_pos_m[bond_nodes[:, 0], :dims]
    nrm = d / np.linalg.norm(d, axis=1)[:, None]
    K = assemble_stiffness(node_pos_m, bond_nodes, k_all, dims)
    u = value.copy()
    u[free] = spsolve(K[free][:, free].tocsc(), -K[free][:, prescribed] @ value[prescribed])
    iterations = 1
    if not compression:
        # Tension-only: minimize the convex, C1 energy 0.5 sum k max(0, s)^2 over the free DOFs
        # (s = small-strain stretch), from the linear solution. The energy is positively
        # homogeneous of degree 2 in the prescribed displacement, so the force is 2 E.
        from scipy.optimize import minimize

        def energy_and_gradient(x):
            full = value.copy()
            full[free] = x
            du = full.reshape(n, dims)
            s = np.maximum(np.sum((du[bond_nodes[:, 1]] - du[bond_nodes[:, 0]]) * nrm, axis=1), 0.0)
            fb = (k_all * s)[:, None] * nrm
            g = np.zeros((n, dims))
            np.add.at(g, bond_nodes[:, 1], fb)
            np.add.at(g, bond_nodes[:, 0], -fb)
            return 0.5 * float(np.sum(k_all * s * s)), g.ravel()[free]

        res = minimize(energy_and_gradient, u[free], jac=True, method="L-BFGS-B",
                       options={"maxiter": max_iterations, "maxcor": 30, "ftol": 1e-15, "gtol": 1e-12})  # fmt: skip
        u[free] = res.x
        iterations = int(res.nit)
    du = u.reshape(n, dims)
    stretch = np.sum((du[bond_nodes[:, 1]] - du[bond_nodes[:, 0]]) * nrm, axis=1)
    loaded = stretch if compression else np.maximum(stretch, 0.0)
    force = float(np.sum(k_all * loaded * loaded))  # 2 x energy at unit displacement
    slack = 0 if compression else int(np.sum(stretch <= 1e-9))
    return {"stiffness_N_per_m": force, "slack_bonds": slack, "iterations": iterations, "displacement": du}


def model_pull_stiffness(model, fixed_clamp: str, pulled_clamp: str, axis: int = 0) -> dict:
    """:func:`static_pull_stiffness` for a built Model, its bond law's compression flag and its clamps."""
    film = model.film
    return static_pull_stiffness(
        film.node_pos_m,
        film.bond_nodes,
        model.bond_stiffness_np,
        model.clamp_nodes[fixed_clamp],
        model.clamp_nodes[pulled_clamp],
        axis=axis,
        compression=model.compression,
    )
