"""Calibration: the paper's Eq. 18, the exact lattice formula against an independent static solve."""

import numpy as np

import mulchwarp as mw
from mulchwarp.calibration import static_pull_stiffness


def test_paper_eq18_gives_43_3():
    """k_n = (2/3) D E / (1 + u/W) = 43.3 N/m for the paper's numbers."""
    assert round(mw.paper_bond_stiffness(6.82e6, 1e-5, 1e-3, 0.02), 1) == 43.3


def _free_edge_pull(truss, film, k):
    """Independent static solve: end rows pulled along x by 1, everything else free (one node pinned in y)."""
    P, n = film.node_pos_m, film.node_count
    L = P[:, 0].max()
    left = np.flatnonzero(P[:, 0] <= 1e-12)
    right = np.flatnonzero(P[:, 0] >= L - 1e-12)
    pres = np.zeros(2 * n, bool)
    val = np.zeros(2 * n)
    pres[2 * left] = pres[2 * right] = True
    pres[2 * left[0] + 1] = True  # stop rigid motion in y
    val[2 * right] = 1.0
    u, f = truss.solve(truss.stiffness(P, film.bond_nodes, k), pres, val)
    return f[2 * right].sum(), u.reshape(n, 2)


def _mid_width_strain(film, disp):
    P = film.node_pos_m
    mid = np.flatnonzero(np.abs(P[:, 0] - 0.5 * P[:, 0].max()) < 1e-12)
    top, bottom = mid[np.argmax(P[mid, 1])], mid[np.argmin(P[mid, 1])]
    return (disp[top, 1] - disp[bottom, 1]) / (P[top, 1] - P[bottom, 1])


def test_lattice_formula_matches_static_solve_of_symmetric_strip(truss):
    """Symmetric lattice, compression bonds, free edges: F = k u eps (4N/3 + 1), Poisson 1/3 (to the O(u/L) corner effect)."""
    W, u, k = 0.02, 1e-3, 43.3
    errors = []
    for L in (0.06, 0.24):
        film = mw.rectangle_film(W, L, u, "symmetric")
        force, disp = _free_edge_pull(truss, film, k)
        errors.append(force / mw.strip_stiffness(k, u, W, L, "symmetric", True) - 1.0)
        eps = 1.0 / L
        np.testing.assert_allclose(-_mid_width_strain(film, disp) / eps, mw.lattice_poisson_ratio("symmetric", True), rtol=2e-3)
    assert abs(errors[0]) < 2e-3  # the paper strip
    assert abs(errors[1]) < 0.3 * abs(errors[0])  # an end effect: shrinks like u/L
    # lattice_bond_stiffness inverts the formula: the long strip then has modulus E
    film = mw.rectangle_film(W, 0.24, u, "symmetric")
    f_exact, _ = _free_edge_pull(truss, film, mw.lattice_bond_stiffness(6.82e6, 1e-5, u, W, "symmetric", True))
    np.testing.assert_allclose(f_exact, 6.82e6 * 1e-5 * W / 0.24, rtol=1e-3)


def test_lattice_formula_asymmetric_free_shear(truss):
    """Asymmetric lattice, free edges and free shear: only the N + 1 axial rows carry load."""
    W, L, u, k = 0.01, 0.03, 1e-3, 43.3
    film = mw.rectangle_film(W, L, u, "asymmetric")
    force, _ = _free_edge_pull(truss, film, k)
    np.testing.assert_allclose(force, mw.strip_stiffness(k, u, W, L, "asymmetric", True), rtol=1e-6)


def test_paper_calibration_is_softer_than_target():
    """With Eq. 18 the free-edge symmetric strip is softer than E D W / L (it neglects the Poisson contraction)."""
    k = mw.paper_bond_stiffness(6.82e6, 1e-5, 1e-3, 0.02)
    target = 6.82e6 * 1e-5 * 0.02 / 0.06
    assert mw.strip_stiffness(k, 1e-3, 0.02, 0.06, "symmetric", True) < 0.9 * target


def test_static_solver_tension_only_has_no_compressed_bond_and_is_softer():
    """The library's tension-only static solve: softer than with compression, and no slack bond is counted."""
    film = mw.rectangle_film(0.01, 0.03, 1e-3)
    k = np.full(film.bond_count, 43.3)
    fx, mv = film.nodes_in_box(hi=(0, None, None)), film.nodes_in_box(lo=(0.03, None, None))
    comp = static_pull_stiffness(film.node_pos_m, film.bond_nodes, k, fx, mv, compression=True)
    tens = static_pull_stiffness(film.node_pos_m, film.bond_nodes, k, fx, mv, compression=False)
    assert tens["stiffness_N_per_m"] < comp["stiffness_N_per_m"]
    assert tens["slack_bonds"] > 0
    assert tens["stiffness_N_per_m"] > mw.strip_stiffness(43.3, 1e-3, 0.01, 0.03, "symmetric", False)
