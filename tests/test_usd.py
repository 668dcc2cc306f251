"""USD export: time samples, values, masks, holes, metadata, interrupted runs, reader round trip."""

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from mulchwarp.protocols import tensile
from mulchwarp.protocol import run_protocol
from mulchwarp.usd import broken_facets, describe_run, read_run_usd

SMALL = dict(width_m=0.004, length_m=0.012, speedup=2000.0, frames=40, usd_every=1, max_elongation=3.0, pace_max=1.0)  # codes = real time


def _run(tmp_path, name="run.usda", columns=None, **over):
    setup = tensile.build(tensile.TensileConfig(**{**SMALL, **over}))
    setup.spec.dense_until_elongation = 0.0  # one CSV row per frame
    if columns:
        setup.spec.columns.update(columns)
    result = run_protocol(setup.spec, tmp_path, usd_path=tmp_path / name, usd_metadata={"protocol": "tensile", "note": "test"}, progress=False)
    return setup, result


def test_usd_time_samples_values_masks_and_metadata(tmp_path):
    """Frames, rate, points per frame, intact flags from the breaking frame on, holes, stage metadata."""
    setup, result = _run(tmp_path)
    stage = Usd.Stage.Open(str(tmp_path / "run.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    frames = result.frames
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Run/Film"))
    codes = mesh.GetPointsAttr().GetTimeSamples()
    assert len(codes) == len(frames)
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == codes[-1]
    # time code / rate = simulated time of the frame; regular frames on whole codes
    rate = stage.GetTimeCodesPerSecond()
    np.testing.assert_allclose(np.array(codes) / rate, [f.time_s for f in frames], rtol=1e-12)
    np.testing.assert_allclose(codes[:10], np.arange(10), atol=1e-9)
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Run/Bonds"))
    intact_attr = UsdGeom.PrimvarsAPI(curves.GetPrim()).GetPrimvar("intact").GetAttr()
    broke_at = None
    for k, f in enumerate(frames):
        t = codes[k]
        pts = np.array(mesh.GetPointsAttr().Get(t), dtype=np.float32)
        assert np.array_equal(pts, f.node_pos_m)
        intact = np.array(intact_attr.Get(t)) != 0
        assert np.array_equal(intact, f.bond_intact)
        holes = np.array(mesh.GetHoleIndicesAttr().Get(t) or [], dtype=np.int64)
        assert np.array_equal(np.sort(holes), broken_facets(setup.film.facet_bonds, f.bond_intact))
        if broke_at is None and not intact.all():
            broke_at = k
    assert broke_at is not None, "the small strip should break"
    first = np.flatnonzero(~frames[broke_at].bond_intact)
    for k in range(broke_at, len(frames)):
        assert not (np.array(intact_attr.Get(codes[k]))[first] != 0).any()  # flagged from frame k on
    meta = stage.GetRootLayer().customLayerData
    assert "mulchwarp_version" in meta and "warp_version" in meta and '"note": "test"' in meta["run"]
    assert meta["node_count"] == setup.model.node_count


def test_reader_round_trip_is_exact(tmp_path):
    """read_run_usd gives back the float32 positions and masks of every frame exactly."""
    setup, result = _run(tmp_path, name="run.usdc")
    run = read_run_usd(tmp_path)
    assert run.frame_count == len(result.frames)
    for k, f in enumerate(result.frames):
        assert np.array_equal(run.node_pos_m[k], f.node_pos_m)
        assert np.array_equal(run.bond_intact[k], f.bond_intact)
        assert np.array_equal(run.bond_strain[k], f.bond_strain)
    assert np.array_equal(run.bond_nodes, setup.film.bond_nodes)
    text = describe_run(tmp_path / "run.usdc")
    assert f"frames: {len(result.frames)}" in text and f"nodes: {setup.model.node_count}" in text


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_interrupted_run_leaves_a_valid_file(tmp_path, exc):
    """An exception (or Ctrl-C) midway still leaves a USD file that opens with the frames so far."""
    calls = {"n": 0}

    def explode(ctx):
        calls["n"] += 1
        if calls["n"] == 6:
            raise exc("stop")
        return 0.0

    if exc is KeyboardInterrupt:
        setup, result = _run(tmp_path, columns={"boom": explode})
        assert result.status == "interrupted"
        written = len(result.frames)
    else:
        with pytest.raises(RuntimeError):
            _run(tmp_path, columns={"boom": explode})
        written = 5
    run = read_run_usd(tmp_path / "run.usda")
    assert run.frame_count == written == 5
    lines = (tmp_path / "curve.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + 5  # header + complete rows so far
