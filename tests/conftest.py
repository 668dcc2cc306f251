"""Shared fixtures: Warp on CPU, quiet; small films and models."""

import numpy as np
import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING
wp.init()

import mulchwarp as mw  # noqa: E402


@pytest.fixture(scope="session")
def device():
    return "cpu"


def strip_model(width_m=0.004, length_m=0.012, spacing_m=1e-3, topology="symmetric", k=43.3, break_force=np.inf,
                compression=False, device="cpu", law=None, mass_scale=1.0):
    """A strip along x with clamps 'fixed' (x = 0) and 'moving' (x = L), all DOFs locked."""
    film = mw.rectangle_film(width_m, length_m, spacing_m, topology)
    law = law or mw.ElasticBond(k, break_force, compression)
    b = mw.ModelBuilder(film, mw.FilmMaterial(), law, mass_scale=mass_scale)
    b.add_clamp("fixed", film.nodes_in_box(hi=(0.0, None, None)))
    b.add_clamp("moving", film.nodes_in_box(lo=(length_m, None, None)))
    return b.finalize(device)


@pytest.fixture
def without_numpy_avx512():
    """``run(code)``: the stdout lines of the Python snippet ``code`` run in a new process with NumPy's AVX-512 code
    turned off (NPY_DISABLE_CPU_FEATURES; NumPy's transcendental ufuncs differ in the last bit with it, docs/soil.md,
    "Another CPU"). On a CPU without AVX-512 the process takes the code this one does."""
    import os
    import subprocess
    import sys

    def run(code: str) -> list:
        env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300,
                              check=True).stdout.splitlines()  # fmt: skip

    return run


@pytest.fixture
def under_openblas_kernels():
    """``run(code)``: {kernel set: the stdout words of the Python snippet ``code``}, each run in a new process with
    OpenBLAS forced to that set of CPU kernels (OPENBLAS_CORETYPE: Nehalem and Sandybridge, which any x86-64 CPU of the
    last decade runs; docs/soil.md, "OpenBLAS's kernels"). Skips where NumPy and SciPy are not the wheels' OpenBLAS on
    x86-64."""
    import os
    import subprocess
    import sys

    from mulchwarp.resume import blas_cores

    if None in blas_cores().values() or os.uname().machine != "x86_64":
        pytest.skip("not the OpenBLAS of the NumPy and SciPy wheels on x86-64")

    def run(code: str) -> dict:
        got = {}
        for core in ("Nehalem", "Sandybridge"):
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                                 env={**os.environ, "OPENBLAS_CORETYPE": core})  # fmt: skip
            assert out.returncode == 0, out.stderr
            got[core] = out.stdout.split()
        return got

    return run


@pytest.fixture
def make_strip():
    """Factory fixture: ``make_strip(**kwargs)`` builds a clamped strip model (see strip_model)."""
    return strip_model


class Truss:
    """Independent small-strain reference: 2D truss stiffness of axial springs, and a prescribed-displacement solve."""

    @staticmethod
    def stiffness(pos_m, bonds, k_per_bond):
        from scipy.sparse import coo_matrix

        P = np.asarray(pos_m)[:, :2]
        n = P.shape[0]
        k_per_bond = np.broadcast_to(np.asarray(k_per_bond, dtype=float), (len(bonds),))
        rows, cols, vals = [], [], []
        for b, (i, j) in enumerate(bonds):
            e = (P[j] - P[i]) / np.linalg.norm(P[j] - P[i])
            ke = k_per_bond[b] * np.outer(e, e)
            for p, q, s in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
                for a in range(2):
                    for c in range(2):
                        rows.append(2 * p + a)
                        cols.append(2 * q + c)
                        vals.append(s * ke[a, c])
        return coo_matrix((vals, (rows, cols)), shape=(2 * n, 2 * n)).tocsr()

    @staticmethod
    def solve(K, prescribed, values):
        """Displacements with DOFs ``prescribed`` (bool mask) set to ``values``; returns (u, K u)."""
        from scipy.sparse.linalg import spsolve

        u = np.where(prescribed, values, 0.0).astype(float)
        free = ~prescribed
        u[free] = spsolve(K[free][:, free].tocsc(), -K[free][:, prescribed] @ u[prescribed])
        return u, K @ u


@pytest.fixture
def truss():
    """The independent truss reference (:class:`Truss`)."""
    return Truss
