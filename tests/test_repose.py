"""Angle of repose (lifting cylinder): the heap fit, and the trends with friction and rolling resistance, on a small tube."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mulchwarp.protocols import repose
from mulchwarp.reference import read_heap_profile

SMALL = dict(cylinder_diameter_m=0.016, fill_height_m=0.02, lift_speed_m_s=0.05, settle_time_s=0.15, frames=30)


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mulchwarp-cache"))


def test_the_fit_recovers_the_angle_of_a_cone():
    # particles on the surface of a cone of 30 degrees (and under it): the fitted angle is the cone's
    rng = np.random.default_rng(0)
    r = 1e-3
    rho = rng.uniform(0.0, 0.04, 6000)
    phi = rng.uniform(0.0, 2 * math.pi, 6000)
    top = (0.04 - rho) * math.tan(math.radians(30.0))
    z = rng.uniform(0.0, 1.0, 6000) ** 0.2 * top - r  # denser near the surface
    pos = np.stack([rho * np.cos(phi), rho * np.sin(phi), np.maximum(z, r)], axis=1)
    fit = repose.repose_angle(pos, np.full(len(pos), r))
    assert fit["angle_deg"] == pytest.approx(30.0, abs=2.0)


def _angle(tmp_path, name, usd=False, reference=None, **kw):
    return repose.run(repose.ReposeConfig(**SMALL, **kw), out_dir=tmp_path / name, progress=False, write_usd=usd, reference=reference)


MEASURED_DEG = 28.0  # a measured heap (mm): a straight flank of 28 deg from 9 mm high on the axis to its toe, then the plate


def _measured_profile(path):
    r = np.linspace(0.0, 24.0, 25)
    h = np.maximum(9.0 - r * math.tan(math.radians(MEASURED_DEG)), 0.0)
    path.write_text("radius_mm,height_mm\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(r, h)))
    return path


def test_rolling_resistance_and_friction_steepen_the_heap(tmp_path, caplog):
    """On this 16 mm tube (163 free grains) the heap is 2-3 grains high: its fitted angle is the grains' roughness
    (seeds 0, 1, 2 gave 24.7/14.1/11.6 deg at mu_r 0.05 and 20.4/17.2/32.7 deg at 0.4), so the test checks what all
    the grains say: with more rolling resistance, or more friction, the heap stands taller and its grains run out
    less far (the same order for seeds 0, 1 and 2, by 0.9-4.3 mm of height and 0.7-1.7 mm of mean distance). The
    angle's own trend is measured at full size (docs/soil.md: the 30 mm tube, 921 grains)."""
    low = _angle(tmp_path, "low", soil_rolling_friction=0.05)
    high = _angle(tmp_path, "high", usd=True, reference=_measured_profile(tmp_path / "heap.csv"), soil_rolling_friction=0.4)
    slippery = _angle(tmp_path, "slippery", soil_friction=0.1, soil_rolling_friction=0.4)
    assert high["status"] == "separated" and ("at rest" in high["message"] or "after the tube cleared" in high["message"])  # it stopped
    run_out = "mean_grain_radius_from_axis_m"
    assert high["heap_height_m"] > low["heap_height_m"] + 0.3e-3 and high[run_out] < low[run_out] - 0.3e-3  # rolling resistance
    assert high["heap_height_m"] > slippery["heap_height_m"] + 0.3e-3 and high[run_out] < slippery[run_out] - 0.3e-3  # friction
    on_disk = json.loads((tmp_path / "high" / "summary.json").read_text())
    assert on_disk["angle_deg"] == high["angle_deg"]
    for name in ("curve.csv", "profile.png", "config.resolved.json"):
        assert (tmp_path / "high" / name).is_file()
    # no film: its resolved inputs list none of the film's, and give back the same config
    from mulchwarp.config import FILM_ONLY_FIELDS, config_from_dict

    resolved = json.loads((tmp_path / "high" / "config.resolved.json").read_text())
    assert not FILM_ONLY_FIELDS & set(resolved["config"]) and resolved["bond_law"] is None and "soil_friction" in resolved["config"]
    assert config_from_dict(repose.ReposeConfig, resolved["config"]) == repose.ReposeConfig(**SMALL, soil_rolling_friction=0.4)
    assert on_disk["bond_law"] is None and on_disk["quasi_static"] is None and "film_stable_mass" not in on_disk  # (an empty lattice's)
    assert on_disk["particle_steps_per_second"] > 0 and on_disk["node_steps_per_second"] is None
    # --reference: the measured heap's angle by the same fit (a straight flank: exactly its angle), and the differences
    ref = high["reference"]
    assert ref["angle_deg"] == pytest.approx(MEASURED_DEG, abs=1e-9) and ref["heap_height_m"] == pytest.approx(9e-3, rel=1e-12)
    assert ref["angle_difference_deg"] == pytest.approx(high["angle_deg"] - MEASURED_DEG, abs=1e-9)
    assert ref["heap_height_difference_m"] == pytest.approx(high["heap_height_m"] - 9e-3, abs=1e-12)
    rc, top = np.array(high["profile_r_m"]), np.array([np.nan if v is None else v for v in high["profile_top_m"]])
    # the run's own profile as a measured one: read by the run's rule (the heap above 1.5 grain diameters, not above 5 %
    # of its height, which took in the grains that ran out around it: 0.9 deg and 15 mm off on a default heap), it
    # differs by 0
    own = tmp_path / "own.csv"
    own.write_text("radius_m,height_m\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(rc, top) if np.isfinite(b)))
    self_cmp = repose.compare_heap(read_heap_profile(own), high)
    assert self_cmp["angle_difference_deg"] == pytest.approx(0.0, abs=1e-9) and self_cmp["heap_radius_difference_m"] == 0.0
    both = np.isfinite(top) & (rc <= 24e-3)
    r_mm = np.linspace(0.0, 24.0, 25)  # the measured points, straight between them
    measured = np.interp(rc[both], r_mm * 1e-3, np.maximum(9.0 - r_mm * math.tan(math.radians(MEASURED_DEG)), 0.0) * 1e-3)
    assert ref["rms_height_difference_m"] == pytest.approx(float(np.sqrt(np.mean((top[both] - measured) ** 2))), rel=1e-9)
    assert on_disk["reference"]["angle_deg"] == ref["angle_deg"] and "measured profile heap.csv: 28.0 deg" in repose.format_summary(high)
    from mulchwarp.protocols import headlines
    from mulchwarp.runfolder import describe_folder

    inspected = describe_folder(tmp_path / "high", headlines())  # inspect's lines: the comparison, as summary.json has it
    assert f"results: angle_deg {high['angle_deg']:.6g}, " in "\n".join(inspected), inspected
    assert f"reference: heap.csv: angle_difference_deg {ref['angle_difference_deg']:.4g}, " in "\n".join(inspected), inspected
    header = (tmp_path / "high" / "curve.csv").read_text().splitlines()[0].split(",")
    film_columns = {"tube_force_z_N", "tube_contacts", "max_penetration_m", "soil_film_force_z_N", "soil_film_overlap_ratio",
                    "film_stable_mass_node_steps", "kinetic_energy_J", "elastic_energy_J", "load_pace"}  # (zeros: the tube's drag is the soil's)
    assert not film_columns & set(header) and {"tube_soil_force_z_N", "soil_body_overlap_ratio", "heap_height_m"} <= set(header)
    assert high["max_soil_body_overlap_ratio"] < 0.1
    # the run is expected to stop by the time the tube has risen past the top of a cone of the fill's volume at 40 deg
    # and the settle time has passed (the announced time and the progress count to there): each of the three did, well
    # before the planned end, and not much before the expected one (with the fill's top as the bound, 1.2-1.7 x later)
    from mulchwarp.protocol import expected_steps, planned_steps

    for kw, got in (({"soil_rolling_friction": 0.05}, low), ({"soil_rolling_friction": 0.4}, high),
                    ({"soil_friction": 0.1, "soil_rolling_friction": 0.4}, slippery)):  # fmt: skip
        spec = repose.build(repose.ReposeConfig(**SMALL, **kw)).spec
        assert got["steps"] <= expected_steps(spec) < min(0.6 * planned_steps(spec), 1.3 * got["steps"]), kw
    # a soil-only run folder: the USD holds the soil and the tube; VTK export writes the soil
    from mulchwarp.usd import read_run_usd
    from mulchwarp.vtk import export_vtk

    run = read_run_usd(tmp_path / "high")
    from mulchwarp.usd import describe_run

    text = describe_run(tmp_path / "high")  # (inspect's USD lines: no lattice of zero nodes, no broken-bond count of it)
    assert "film: none" in text and "nodes:" not in text and "broken at last frame" not in text and "soil: " in text
    assert run.soil_pos_m.shape[1] == high["particles"] + high["base_particles"] and run.node_pos_m.shape[1] == 0
    export_vtk(tmp_path / "high")
    assert sorted((tmp_path / "high" / "vtk").glob("soil_*.vtu")) and not sorted((tmp_path / "high" / "vtk").glob("frame_*.vtu"))
    import meshio  # the tube is exported posed: lifted at the last frame by the height the USD's pose says

    tubes = sorted((tmp_path / "high" / "vtk").glob("body_tube_*.vtu"))
    first, last = meshio.read(tubes[0]).points, meshio.read(tubes[-1]).points
    k = [name for name, _, _ in run.body_meshes].index("tube")
    assert len(tubes) == run.frame_count and last[:, 2].min() - first[:, 2].min() == pytest.approx(run.body_matrix[-1, k, 2, 3], abs=1e-9)
    assert run.body_matrix[-1, k, 2, 3] > 0
    assert (tmp_path / "high" / "side.png").is_file()
    # a folder without its summary (a killed run): replot rebuilds it with the repose's own checks, not a tensile
    # test's (no "not quasi-static at small strain" about clamp forces a repose has none of)
    import logging

    from mulchwarp.protocols import replot

    (tmp_path / "high" / "summary.json").unlink()
    curve = (tmp_path / "high" / "curve.csv").read_text().splitlines(keepends=True)
    head, row = curve[0].strip().split(","), curve[2].strip().split(",")
    row[head.index("elongation")] = "0.01"  # killed early, with a row in the tensile fit's window (the default run's rows are)
    (tmp_path / "high" / "curve.csv").write_text("".join([*curve[:2], ",".join(row) + "\n"]))
    with caplog.at_level(logging.WARNING):
        replot(tmp_path / "high")
    assert not [r for r in caplog.records if "quasi-static" in r.getMessage()], caplog.text
    assert "angle_deg" in json.loads((tmp_path / "high" / "summary.json").read_text())


def test_an_interrupted_repose_says_its_heap_is_not_finished(tmp_path, monkeypatch):
    """Ctrl-C while the tube still holds the soil: the summary and its text say the heap is not finished."""
    from mulchwarp import observers

    write, seen = observers.CsvObserver.on_row, {"rows": 0}

    def on_row(self, ctx):  # Ctrl-C at the 4th row
        seen["rows"] += 1
        if seen["rows"] == 4:
            raise KeyboardInterrupt
        write(self, ctx)

    monkeypatch.setattr(observers.CsvObserver, "on_row", on_row)
    summary = _angle(tmp_path, "cut")
    assert summary["status"] == "interrupted" and summary["heap_finished"] is False
    assert "the heap is not finished (the run was interrupted)" in repose.format_summary(summary)
    monkeypatch.setattr(observers.CsvObserver, "on_row", write)
    whole = _angle(tmp_path, "whole")
    assert whole["heap_finished"] is True and "not finished" not in repose.format_summary(whole)


def test_a_sweep_trials_preparation_lines_carry_its_folder_name(tmp_path, monkeypatch, capsys):
    # a fresh cache: the trial fills its tube and says so, on its worker's output, led by its folder's name (trials of a
    # sweep run side by side); the run itself stays quiet (progress=False)
    import dataclasses

    from mulchwarp.sweep import run_trial

    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(tmp_path / "cache"))
    cfg = dataclasses.asdict(repose.ReposeConfig(**SMALL))
    r = run_trial("repose", cfg, str(tmp_path / "mu0.5_seed0"), write_usd=False, pictures=False)
    assert r["status"] == "separated", r["message"]
    lines = capsys.readouterr().out.splitlines()
    assert lines and all(line.startswith("[mu0.5_seed0] repose: filling the tube") for line in lines), lines
    assert lines[-1].startswith("[mu0.5_seed0] repose: filling the tube: done in ")



def _changed(f):
    """A value of film-only field ``f`` other than its default (valid or not: the film check comes first)."""
    import dataclasses

    d = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if isinstance(d, bool):
        return not d
    if isinstance(d, str):
        return {"bond_law": "cohesive", "topology": "asymmetric", "stiffness_calibration": "lattice"}[f.name]
    if isinstance(d, int):
        return d + 1
    if d is None:
        return ((0.0, 1.0), (1.0, 2.0)) if f.name == "hardening_table" else 0.25
    return 0.5 if math.isinf(d) else (0.5 * d if d else 0.1)


def _csv(path, text: str) -> str:
    path.write_text(text)
    return str(path)


def test_the_repose_test_refuses_every_film_input_and_offers_none_of_its_flags(tmp_path, capsys, monkeypatch):
    """The lifting-cylinder test has no film: each film input (lattice, material, bond law and its keys, the film's
    pace, damping, self-contact and display width, the film-soil pair) is refused at any value but its default, by the
    config (TOML, sweeps, fits, Python) and on the command line, naming the key and its flag, before anything runs; its
    --help lists none of them (the film protocols all of theirs), and a run's config.resolved.json none either."""
    import dataclasses

    from mulchwarp.cli import build_parser, main
    from mulchwarp.config import FILM_ONLY_FIELDS, FilmRunConfig, config_from_dict, film_only_fields
    from mulchwarp.errors import InputError
    from mulchwarp.protocols.pickup import PickupConfig
    from mulchwarp.soilconfig import SoilFields

    film = film_only_fields(repose.ReposeConfig)
    assert len(film) > 30 and {f.name for f in film} == FILM_ONLY_FIELDS
    # every bond-law key, every film-soil key and every film-group key but gravity (which the heap falls under) is one
    assert {f.name for f in dataclasses.fields(FilmRunConfig) if f.metadata.get("group") in ("film", "law")} - FILM_ONLY_FIELDS == {"gravity_m_s2"}
    assert {f.name for f in dataclasses.fields(SoilFields) if f.name.startswith("film_")} <= FILM_ONLY_FIELDS
    for f in film:
        with pytest.raises(InputError, match=rf"^{f.name}: the angle-of-repose test has no film"):
            repose.ReposeConfig(**{f.name: _changed(f)})
        PickupConfig(**{f.name: getattr(PickupConfig(), f.name)})  # (a film protocol takes the key)
    assert repose.ReposeConfig(**SMALL) == config_from_dict(repose.ReposeConfig, dataclasses.asdict(repose.ReposeConfig(**SMALL)))
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices
    flags = [f.metadata["flag"] for f in film if f.metadata.get("flag")] + ["--compression", "--tension-only"]
    repose_help, pickup_help = sub["repose"].format_help(), sub["pickup"].format_help()
    from mulchwarp.config import unused_inputs

    pickup_reads = [f.metadata["flag"] for f in film if f.metadata.get("flag") and f.name not in unused_inputs(PickupConfig)]
    assert not [fl for fl in flags if fl in repose_help] and all(fl in pickup_help for fl in pickup_reads) and len(pickup_reads) > 25
    assert "--soil-friction" in repose_help and "--dt-s" in repose_help and "--gravity" in repose_help
    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(tmp_path / "cache"))
    (tmp_path / "cache").mkdir()
    for argv, named in ((["--spacing-mm", "0.5"], "(flag --spacing-mm)"), (["--bond-law", "cohesive"], "(flag --bond-law)"),
                        (["--compression"], "compression: the angle-of-repose test has no film"),
                        (["--compression", "--tension-only"], "exclude each other"),
                        (["--reference", _csv(tmp_path / "curve.csv", "displacement_mm,force_N\n0,0\n1,1\n2,1.5\n3,0\n")],
                         "radius_m (or radius_mm) and height_m (or height_mm)"),  # the other protocols' force curve, not a heap
                        (["--reference", _csv(tmp_path / "flat.csv", "radius_mm,height_mm\n0,0\n1,0\n2,0\n3,0\n")], "no height above 0"),
                        (["--reference", _csv(tmp_path / "short.csv", "radius_mm,height_mm\n0,3\n1,2\n2,1\n")], "at least 4 data rows"),
                        (["--reference", _csv(tmp_path / "inside.csv", "radius_mm,height_mm\n-1,3\n0,3\n1,2\n2,1\n")], "radius must be >= 0")):  # fmt: skip
        assert main(["repose", *argv, "--out", str(tmp_path / "run")]) == 2
        err = capsys.readouterr().err
        assert named in err, err
        assert not (tmp_path / "run").exists() and not any((tmp_path / "cache").iterdir())  # before the fill was prepared
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "summary.json").write_text("{}")  # a previous run's folder: refused before the fill, not after it
    assert main(["repose", "--out", str(tmp_path / "full")]) == 2
    assert "is not empty" in capsys.readouterr().err and not any((tmp_path / "cache").iterdir())
