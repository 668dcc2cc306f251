"""VTK export of a run for ParaView (the viewer YADE, LIGGGHTS and EDEM users review DEM runs in).

``mulchwarp export RUN --format vtk`` writes ``RUN/vtk/frame_00000.vtu ...`` (one
unstructured grid per USD frame, written by meshio) and ``RUN/vtk/RUN.pvd``, the
ParaView collection that orders them by simulated time. Each frame holds the film's
facets (triangles) and bonds (lines) with cell data ``strain`` (bond strain; a facet
carries the largest of its bonds') and ``intact`` (1/0), and point data
``displacement_m`` (from the rest position). A run with soil also gets
``RUN/vtk/soil_00000.vtu ...`` (the particles written to the USD, as vertices with point
data ``radius_m``; show them with ParaView's Glyph filter, sphere, scale by radius), as
part 1 of the same collection, and each body (tool, walls) ``body_<name>_00000.vtu ...``, its
triangles posed at each frame, as parts 2, 3, ...
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .errors import InputError


def export_vtk(run_dir, out_dir=None) -> Path:
    """Write the VTK time series of a run folder (or USD file); returns the .pvd path."""
    import meshio

    from .usd import find_usd, read_run_usd

    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise InputError(f"{run_dir} does not exist")
    try:
        usd_path = find_usd(run_dir)
    except FileNotFoundError:
        raise InputError(f"{run_dir}: no USD file to export (the run used --no-usd?)") from None
    run = read_run_usd(usd_path)
    if run.frame_count == 0:
        raise InputError(f"{usd_path} holds no frames")
    base = run_dir if run_dir.is_dir() else run_dir.parent
    out = Path(out_dir) if out_dir else base / "vtk"
    out.mkdir(parents=True, exist_ok=True)
    has_film = run.node_pos_m.shape[1] > 0 and run.facet_nodes.size > 0  # a soil-only run (repose) has none
    rest = run.node_pos_m[0].astype(np.float64)
    facets = run.facet_nodes
    facet_bonds = None
    if has_film:
        # the bonds of each facet edge, to give a facet the largest strain of its bonds
        key = {tuple(sorted(b)): i for i, b in enumerate(run.bond_nodes.tolist())}
        facet_bonds = np.array([[key[tuple(sorted((f[0], f[1])))], key[tuple(sorted((f[1], f[2])))], key[tuple(sorted((f[2], f[0])))]]
                                for f in facets.tolist()], dtype=np.int64)  # fmt: skip
    entries = []
    for k in range(run.frame_count):
        if has_film:
            pos = run.node_pos_m[k].astype(np.float64)
            intact = run.bond_intact[k]
            strain = run.bond_strain[k].astype(np.float64)
            facet_intact = intact[facet_bonds].all(axis=1)
            mesh = meshio.Mesh(
                points=pos,
                cells=[("triangle", facets.astype(np.int64)), ("line", run.bond_nodes.astype(np.int64))],
                point_data={"displacement_m": pos - rest},
                cell_data={
                    "strain": [strain[facet_bonds].max(axis=1), strain],
                    "intact": [facet_intact.astype(np.int32), intact.astype(np.int32)],
                },
            )
            name = f"frame_{k:05d}.vtu"
            tmp = out / f".{name}.tmp.vtu"
            meshio.write(tmp, mesh, file_format="vtu")
            os.replace(tmp, out / name)
            entries.append((float(run.time_s[k]), name, 0))
        if run.soil_pos_m is not None:
            sp = run.soil_pos_m[k].astype(np.float64)
            smesh = meshio.Mesh(points=sp, cells=[("vertex", np.arange(len(sp), dtype=np.int64).reshape(-1, 1))],
                                point_data={"radius_m": run.soil_radius_m})  # fmt: skip
            sname = f"soil_{k:05d}.vtu"
            stmp = out / f".{sname}.tmp.vtu"
            meshio.write(stmp, smesh, file_format="vtu")
            os.replace(stmp, out / sname)
            entries.append((float(run.time_s[k]), sname, 1))
        if run.body_matrix is not None:
            for b, (bname, pts, tris) in enumerate(run.body_meshes):
                m = run.body_matrix[k, b]
                bmesh = meshio.Mesh(points=pts @ m[:3, :3].T + m[:3, 3], cells=[("triangle", tris)])
                name_b = f"body_{bname}_{k:05d}.vtu"
                btmp = out / f".{name_b}.tmp.vtu"
                meshio.write(btmp, bmesh, file_format="vtu")
                os.replace(btmp, out / name_b)
                entries.append((float(run.time_s[k]), name_b, 2 + b))
    pvd = out / f"{base.name or 'run'}.pvd"
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
    lines += [f'    <DataSet timestep="{t:.9g}" group="" part="{part}" file={quoteattr(name)}/>' for t, name, part in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    tmp = pvd.with_name(f".{pvd.name}.tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, pvd)
    return pvd
