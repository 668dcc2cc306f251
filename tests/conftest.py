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
def make_strip():
    """Factory fixture: ``make_strip(**kwargs)`` builds a clamped strip model (see strip_model)."""
    return strip_model
