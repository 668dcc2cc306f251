"""Tine pickup (issue 13, first version): the preview scene's run folder and its invariants."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mulchwarp.protocols import pickup


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mulchwarp-cache"))


def test_preview_run_folder_and_mass_bookkeeping(tmp_path):
    summary = pickup.run(pickup.PickupConfig(preview=True, frames=40), out_dir=tmp_path / "p", progress=False)
    for name in ("curve.csv", "summary.json", "curve.png", "side.png", "top.png", "pickup.usdc", "config.resolved.json"):
        assert (tmp_path / "p" / name).is_file()
    on_disk = json.loads((tmp_path / "p" / "summary.json").read_text())
    assert on_disk["lifted_fraction"] == summary["lifted_fraction"]
    # the pieces add up to the film: lifted + left = 1, fragment masses sum to the film's
    assert summary["lifted_fraction"] + summary["left_in_soil_fraction"] == pytest.approx(1.0)
    assert summary["fragment_mass_sum_kg"] == pytest.approx(summary["film_mass_kg"], rel=1e-12)
    assert summary["mean_draft_N"] > 0  # the soil resists the tine
    assert summary["max_penetration_m"] < 0.1 * 1e-5  # film nodes stay out of the tine (thickness 10 um)


def test_a_tine_above_the_soil_touches_nothing(tmp_path):
    setup = pickup.build(pickup.PickupConfig(preview=True, frames=20, working_depth_m=-0.015), log=lambda *a: None)
    from mulchwarp.protocol import run_protocol

    result = run_protocol(setup.spec, tmp_path / "above", progress=False)
    assert result.column("broken_bonds").max() == 0
    assert np.abs(result.column("tine_draft_N")).max() == 0.0 and np.abs(result.column("tine_vertical_N")).max() == 0.0
    assert result.column("tine_tip_contacts").max() == 0 and result.column("tine_shank_contacts").max() == 0
    assert result.column("film_lifted_fraction").max() == 0.0


def test_the_default_stop_rule_needs_both_clamps():
    # a protocol without a pull and an anchor clamp (pickup, repose) must not stop, or fail, when bonds break
    from types import SimpleNamespace

    from mulchwarp.protocol import clamps_separated

    assert clamps_separated(SimpleNamespace(spec=SimpleNamespace(pull_clamp=None, anchor_clamp=None), elongation=0.5)) is None
