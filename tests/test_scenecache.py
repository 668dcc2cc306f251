"""The folder of prepared scenes: listing, pruning by last use, and what a read marks used (mulchwarp cache)."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from mulchwarp import InputError, ModelBuilder
from mulchwarp.cli import main
from mulchwarp.scenecache import describe, entries, mark_used, remove, select
from mulchwarp.soil import Soil, SoilMaterial

DAY = 86400.0
NOW = 1.9e9  # epoch seconds

OURS = {  # name -> (kind, days since its last use)
    "pickup_0f223b2b1b754a49782a.npz": ("pickup", 40),
    "pickup_twin_0f223b2b1b754a49782a.npz": ("pickup_twin", 40),
    "pickup_base_ae7a1bf7735cc34cf6b3.npz": ("pickup_base", 2),
    "pullout_3b2a.npz": ("pullout", 11),
    "pullout_base_3b2a.npz": ("pullout_base", 9),
    "repose_77ab.npz": ("repose", 0),
    "bench_bed_20000.npz": ("bench_bed", 100),
    "restitution_damping.json": ("damping", 50),
    ".pickup_0f223b2b1b754a49782a.npz.4242.tmp": ("unfinished", 3),  # a save killed 3 days ago
}
FOREIGN = {"notes.txt": 400, "pickup_notes.npz": 400, "mesh_abc.npz": 400, ".notes.txt.12.tmp": 400}


def _folder(tmp_path):
    for i, (name, (_, days)) in enumerate(OURS.items()):
        p = tmp_path / name
        p.write_bytes(b"x" * (1000 + i))
        os.utime(p, (NOW - days * DAY, NOW - days * DAY))
    for name, days in FOREIGN.items():
        p = tmp_path / name
        p.write_text("not mulchwarp's")
        os.utime(p, (NOW - days * DAY, NOW - days * DAY))
    (tmp_path / "repose_99.npz").mkdir()  # a folder of that name is not a file of ours
    return tmp_path


def test_only_mulchwarps_files_are_listed_with_their_kind_size_and_last_use(tmp_path):
    found = entries(_folder(tmp_path))
    assert {e.path.name: e.kind for e in found} == {n: k for n, (k, _) in OURS.items()}
    assert all(e.size_bytes == (tmp_path / e.path.name).stat().st_size for e in found)
    assert [e.last_used_s for e in found] == sorted(e.last_used_s for e in found)  # oldest use first
    import re

    rows = {m.group(1).strip(): (int(m.group(2)), m.group(3)) for m in re.finditer(r"^  (.+?)\s+(\d+)\s+(\d+(?:\.\d)? k?B)", describe(found, tmp_path), re.M)}
    assert len(rows) == len(OURS) + 1  # a row per kind (one file each here) and the total
    assert rows["pickup, heavy-film twin (unused)"] == (1, f"{(tmp_path / 'pickup_twin_0f223b2b1b754a49782a.npz').stat().st_size / 1000:.1f} kB")
    assert rows["total"] == (len(OURS), f"{sum(e.size_bytes for e in found) / 1000:.1f} kB")
    assert entries(tmp_path / "nowhere") == []


def test_pruning_removes_what_was_not_used_for_n_days_and_never_a_foreign_file(tmp_path):
    found = entries(_folder(tmp_path))
    chosen = select(found, unused_days=10, now_s=NOW)
    # used 11 or more days ago, and the killed save (unfinished writes go after a day)
    assert sorted(e.path.name for e in chosen) == sorted(n for n, (k, d) in OURS.items() if d > 10 or k == "unfinished")
    freed = remove(chosen)
    assert freed == sum(e.size_bytes for e in chosen)
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {n for n, (k, d) in OURS.items() if d <= 10 and k != "unfinished"} | set(FOREIGN) | {"repose_99.npz"}
    assert remove(chosen) == 0  # gone already: nothing more is freed
    # clear: every file of ours, still none of the others
    remove(select(entries(tmp_path), clear=True))
    assert {p.name for p in tmp_path.iterdir()} == set(FOREIGN) | {"repose_99.npz"}


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "3"])
def test_a_bad_number_of_days_is_refused(bad):
    with pytest.raises(InputError, match="unused_days must be a number of days > 0"):
        select([], unused_days=bad)


def test_reading_a_prepared_scene_marks_it_used_and_nothing_outside_the_cache(tmp_path, monkeypatch):
    from mulchwarp.checkpoint import save_checkpoint
    from mulchwarp.soilbed import load_prepared

    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(cache))
    b = ModelBuilder(None)
    b.add_soil(Soil(np.array([[0.0, 0.0, 1e-3], [0.0, 0.0, 3.5e-3]]), 1e-3, SoilMaterial()))
    model = b.finalize("cpu")
    kept, elsewhere = cache / "repose_0123abcd.npz", tmp_path / "repose_0123abcd.npz"
    for p in (kept, elsewhere):
        save_checkpoint(p, model.state(), model.control(), metadata={"what": "test"})
        os.utime(p, (NOW - 30 * DAY, NOW - 30 * DAY))
    before = time.time() - 1.0
    assert load_prepared(kept, model) is not None and load_prepared(elsewhere, model) is not None
    assert kept.stat().st_mtime >= before  # used now: a prune of 10 days keeps it
    assert elsewhere.stat().st_mtime == pytest.approx(NOW - 30 * DAY)  # not the cache's: left as it was
    assert select(entries(cache), unused_days=10) == []
    mark_used(cache / "notes.txt")  # not a file of ours (and not there): nothing happens


def test_the_cache_command_lists_prunes_and_refuses_bad_input(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MULCHWARP_CACHE_DIR", str(_folder(tmp_path)))
    assert main(["cache"]) == 0
    out = capsys.readouterr().out
    assert f"prepared scenes in {tmp_path}" in out and "pickup, heavy-film twin (unused)" in out
    assert len(list(tmp_path.iterdir())) == len(OURS) + len(FOREIGN) + 1  # a listing removes nothing
    assert main(["cache", "--clear"]) == 0
    assert f"removed {len(OURS)} of {len(OURS)} files (all)" in capsys.readouterr().out
    assert {p.name for p in tmp_path.iterdir()} == set(FOREIGN) | {"repose_99.npz"}
    assert main(["cache", "--unused-days", "0"]) == 2
    assert "--unused-days must be a number of days > 0" in capsys.readouterr().err
    assert main(["cache", "--clear", "--unused-days", "3"]) == 2
