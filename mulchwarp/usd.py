"""USD export of a run (time samples) and a reader that turns a run back into NumPy arrays.

Layout of a run stage (Z up, metersPerUnit = 1, ``timeCodesPerSecond`` = output
frames per *simulated* second, time code = simulated time x that rate at constant loading
speed: regular frames fall on whole time codes 0, 1, 2, ...; the frames of the short tail
after separation may fall between them; with adaptive loading the codes follow the loading
clock, the time at the set speed, and ``/Run/Film.mulchwarp:simulatedTime_s`` holds each
frame's simulated time):

* ``/Run/Film`` (Mesh): the PFacets. ``points`` time-sampled every frame (float32).
  Broken facets (any of their bonds broken) are listed in time-sampled
  ``holeIndices``, authored only on frames where the set changes. Holes keep the
  topology fixed, so face index = facet id on every frame (also stored as the
  uniform int primvar ``facetId``): per-facet data lines up without remapping,
  which re-authored topology would break.
* ``/Run/Bonds`` (BasisCurves, linear, 2 vertices per bond): ``points``
  time-sampled; uniform primvars ``intact`` (int, authored when it changes) and
  ``strain`` (float, every frame); constant ``bondNodes`` (int2 pairs).
* ``/Run/Nodes`` (Points, optional): node spheres with width = thickness.
* ``/Run/Clamps/<name>`` (Xform): time-sampled translate of the clamp, with a
  ``Points`` child showing its nodes at rest.
* Layer custom data: mulchwarp and Warp versions, protocol name, inputs (JSON).

The stage is built in memory and saved every ``save_interval_s`` seconds of wall
time and on close by exporting it to a temporary file beside the target and renaming
that over the target: a kill at any moment, even inside a save, leaves a file that
opens with every frame of the last completed save, and a failed save (a full disk)
raises OSError with the last good file in place. Broken bonds get width 0 (hidden);
``displayColor`` shows each bond's load / failure load (blue slack, red at failure).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np


def _pxr():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError as exc:  # pragma: no cover - usd-core is a dependency
        raise ImportError("USD export needs the 'usd-core' package (pip install usd-core)") from exc
    return Gf, Sdf, Usd, UsdGeom, Vt


def broken_facets(facet_bonds: np.ndarray, bond_intact: np.ndarray) -> np.ndarray:
    """Indices of facets with at least one broken bond."""
    return np.flatnonzero(~bond_intact[facet_bonds].all(axis=1)).astype(np.int32)


class UsdRunWriter:
    """Writes the frames of a run progressively to a USD file (.usdc binary or .usda text)."""

    def __init__(
        self,
        path,
        model,
        frames_per_second: float,
        metadata: dict | None = None,
        write_nodes: bool = True,
        save_interval_s: float | None = None,
        display_width_m: float | None = None,
        soil_every: int = 1,
    ):
        Gf, Sdf, Usd, UsdGeom, Vt = _pxr()
        self._Vt, self._Gf = Vt, Gf
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix not in (".usd", ".usdc", ".usda"):
            raise ValueError(f"USD path must end in .usd, .usdc or .usda, got {self.path.name!r}")
        self._tmp = self.path.with_name(f".{self.path.stem}.saving{self.path.suffix}")
        if save_interval_s is None:
            save_interval_s = float(os.environ.get("MULCHWARP_USD_SAVE_INTERVAL_S", 10.0))
        self.model = model
        width = float(display_width_m) if display_width_m is not None else 2.0 * float(model.node_radius_m)
        self.display_width_m = width
        # load / failure load per unit strain (k L0 / F_max): the colour of a bond, one fixed range [0, 1]
        self._load_per_strain = model.bond_load_per_strain_np
        self.frame_count = 0
        self.save_interval_s = float(save_interval_s)
        self._last_save = time.monotonic()
        self._last_intact = None
        self._last_holes = None
        film = model.film
        self._bond_nodes = film.bond_nodes
        self._facet_bonds = film.facet_bonds

        # The stage lives in memory; every save exports it to a temporary file beside the target and
        # renames that over the target, so a kill or a full disk mid-save leaves the last good file.
        stage = Usd.Stage.CreateInMemory()
        self.stage = stage
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(float(frames_per_second))
        stage.SetFramesPerSecond(float(frames_per_second))
        stage.SetStartTimeCode(0.0)
        stage.SetEndTimeCode(0.0)
        root = UsdGeom.Xform.Define(stage, "/Run")
        stage.SetDefaultPrim(root.GetPrim())
        import warp

        from . import __version__

        data = {
            "mulchwarp_version": __version__,
            "warp_version": warp.config.version,
            "node_count": int(model.node_count),
            "bond_count": int(model.bond_count),
            "facet_count": int(model.facet_count),
            "node_radius_m": float(model.node_radius_m),
            "frames_per_simulated_second": float(frames_per_second),
        }
        if metadata:
            from .jsonio import strict_json

            data["run"] = json.dumps(strict_json(metadata), sort_keys=True, allow_nan=False)
        stage.GetRootLayer().customLayerData = data

        mesh = UsdGeom.Mesh.Define(stage, "/Run/Film")
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(model.facet_count, 3, dtype=np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(film.facet_nodes.ravel().astype(np.int32)))
        mesh.CreateDoubleSidedAttr(True)
        pv = UsdGeom.PrimvarsAPI(mesh.GetPrim())
        pv.CreatePrimvar("facetId", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform).Set(
            Vt.IntArray.FromNumpy(np.arange(model.facet_count, dtype=np.int32))
        )
        self._mesh_points = mesh.CreatePointsAttr()
        # the simulated time of every frame [s] (time codes follow the loading clock, which adaptive loading runs ahead of)
        self._sim_time = mesh.GetPrim().CreateAttribute("mulchwarp:simulatedTime_s", Sdf.ValueTypeNames.Double)
        self._mesh_holes = mesh.CreateHoleIndicesAttr()
        self._mesh_extent = mesh.CreateExtentAttr()

        curves = UsdGeom.BasisCurves.Define(stage, "/Run/Bonds")
        curves.CreateTypeAttr(UsdGeom.Tokens.linear)
        curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(model.bond_count, 2, dtype=np.int32)))
        # per-bond widths, time-sampled when the intact set changes: broken bonds get width 0 (hidden)
        self._bond_widths = curves.CreateWidthsAttr()
        curves.SetWidthsInterpolation(UsdGeom.Tokens.uniform)
        self._bond_color = curves.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform)
        cpv = UsdGeom.PrimvarsAPI(curves.GetPrim())
        self._bond_points = curves.CreatePointsAttr()
        self._bond_intact = cpv.CreatePrimvar("intact", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform)
        self._bond_strain = cpv.CreatePrimvar("strain", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform)
        cpv.CreatePrimvar("bondNodes", Sdf.ValueTypeNames.Int2Array, UsdGeom.Tokens.constant).Set(
            Vt.Vec2iArray.FromNumpy(film.bond_nodes.astype(np.int32))
        )

        self._node_points = None
        if write_nodes:
            pts = UsdGeom.Points.Define(stage, "/Run/Nodes")
            pts.CreateWidthsAttr(Vt.FloatArray([width]))
            pts.SetWidthsInterpolation(UsdGeom.Tokens.constant)
            self._node_points = pts.CreatePointsAttr()

        self._body_xform = []
        if model.bodies is not None:
            UsdGeom.Scope.Define(stage, "/Run/Bodies")
            for b in model.bodies.bodies:
                xf = UsdGeom.Xform.Define(stage, f"/Run/Bodies/{_prim_name(b.name)}")
                self._body_xform.append(xf.AddTransformOp(UsdGeom.XformOp.PrecisionDouble))
                if b.shape.mesh is not None:
                    bm = UsdGeom.Mesh.Define(stage, f"/Run/Bodies/{_prim_name(b.name)}/Mesh")
                    bm.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(b.shape.mesh.vertices, dtype=np.float32)))
                    faces = np.asarray(b.shape.mesh.faces, dtype=np.int32)
                    bm.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
                    bm.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
                    bm.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
                    bm.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(0.6, 0.6, 0.65)]))
                else:  # a plane: a large square at its point, for the viewer
                    extent = film.node_pos_m if model.node_count else model.soil.soil.positions_m if model.soil is not None else np.zeros((1, 3))
                    half = 2.0 * float(np.ptp(extent, axis=0).max() + 1e-3)
                    n = np.asarray(b.shape.normal)
                    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
                    t1 /= np.linalg.norm(t1)
                    t2 = np.cross(n, t1)
                    c = np.asarray(b.shape.point_m)
                    quad = np.array([c - half * t1 - half * t2, c + half * t1 - half * t2, c + half * t1 + half * t2, c - half * t1 + half * t2])
                    bm = UsdGeom.Mesh.Define(stage, f"/Run/Bodies/{_prim_name(b.name)}/Mesh")
                    bm.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(quad.astype(np.float32)))
                    bm.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
                    bm.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))
                    bm.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(0.45, 0.35, 0.25)]))
        # the soil: every soil_every-th particle as Points with their diameters as widths, positions time-sampled
        self._soil_points = None
        self._soil_pick = None
        if model.soil is not None:
            if int(soil_every) < 1:
                raise ValueError(f"soil_every must be an integer >= 1, got {soil_every!r}")
            self._soil_pick = np.arange(0, model.soil.count, int(soil_every))
            sp = UsdGeom.Points.Define(stage, "/Run/Soil")
            sp.CreateWidthsAttr(Vt.FloatArray.FromNumpy((2.0 * model.soil.radius_np[self._soil_pick]).astype(np.float32)))
            sp.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
            sp.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(0.55, 0.4, 0.25)]))
            UsdGeom.PrimvarsAPI(sp.GetPrim()).CreatePrimvar("particleId", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex).Set(
                Vt.IntArray.FromNumpy(self._soil_pick.astype(np.int32)))  # fmt: skip
            self._soil_points = sp.CreatePointsAttr()
            data["soil_particle_count"] = int(model.soil.count)
            data["soil_every"] = int(soil_every)
            stage.GetRootLayer().customLayerData = data
        self._clamp_translate = {}
        UsdGeom.Scope.Define(stage, "/Run/Clamps")
        for name in model.clamp_names:
            xf = UsdGeom.Xform.Define(stage, f"/Run/Clamps/{_prim_name(name)}")
            self._clamp_translate[name] = xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
            cp = UsdGeom.Points.Define(stage, f"/Run/Clamps/{_prim_name(name)}/Nodes")
            rest = film.node_pos_m[model.clamp_nodes[name]].astype(np.float32)
            cp.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(rest))
            cp.CreateWidthsAttr(Vt.FloatArray([2.0 * width]))
            cp.SetWidthsInterpolation(UsdGeom.Tokens.constant)
        self.save()

    def write_frame(self, time_s: float, node_pos_m: np.ndarray, bond_intact: np.ndarray, bond_strain: np.ndarray, clamp_offset_m: dict,
                    time_code: float | None = None, body_matrix=None, soil_pos_m=None) -> int:  # fmt: skip
        """Author the frame at simulated time ``time_s``; returns its index.

        ``body_matrix``: (B, 4, 4) world transforms of the bodies (:func:`mulchwarp.observers.body_matrices`).
        ``time_code``: the frame's time code (regular frames: whole numbers); default
        time_s x rate, rounded to 1e-6. Positions are stored as float32. Frames must
        come in increasing time.
        """
        Vt = self._Vt
        k = self.frame_count
        t = float(time_code) if time_code is not None else round(float(time_s) * self.stage.GetTimeCodesPerSecond(), 6)
        pos32 = np.ascontiguousarray(node_pos_m, dtype=np.float32)
        self._mesh_points.Set(Vt.Vec3fArray.FromNumpy(pos32), t)
        self._sim_time.Set(float(time_s), t)
        if len(pos32):
            lo, hi = pos32.min(axis=0), pos32.max(axis=0)
            self._mesh_extent.Set(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi])), t)
        if self._soil_points is not None and soil_pos_m is not None:
            self._soil_points.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(np.asarray(soil_pos_m)[self._soil_pick], dtype=np.float32)), t)
        if self._node_points is not None:
            self._node_points.Set(Vt.Vec3fArray.FromNumpy(pos32), t)
        self._bond_points.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(pos32[self._bond_nodes].reshape(-1, 3))), t)
        intact = np.asarray(bond_intact, dtype=bool)
        if self._last_intact is None or not np.array_equal(intact, self._last_intact):
            self._bond_intact.Set(Vt.IntArray.FromNumpy(intact.astype(np.int32)), t)
            self._bond_widths.Set(Vt.FloatArray.FromNumpy(np.where(intact, self.display_width_m, 0.0).astype(np.float32)), t)
            holes = broken_facets(self._facet_bonds, intact)
            if self._last_holes is None or not np.array_equal(holes, self._last_holes):
                self._mesh_holes.Set(Vt.IntArray.FromNumpy(holes), t)
                self._last_holes = holes
            self._last_intact = intact.copy()
        self._bond_strain.Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(bond_strain, dtype=np.float32)), t)
        load = np.clip(np.asarray(bond_strain, dtype=np.float64) * self._load_per_strain, 0.0, 1.0)
        self._bond_color.Set(Vt.Vec3fArray.FromNumpy(load_colors(load)), t)
        if body_matrix is not None and self._body_xform:
            for op, m in zip(self._body_xform, body_matrix):
                op.Set(self._Gf.Matrix4d(m.T.tolist()), t)  # USD matrices act on row vectors
        for name, op in self._clamp_translate.items():
            off = np.asarray(clamp_offset_m.get(name, (0.0, 0.0, 0.0)), dtype=np.float64)
            op.Set(self._Gf.Vec3d(*off.tolist()), t)
        self.frame_count += 1
        self.stage.SetEndTimeCode(t)
        if time.monotonic() - self._last_save > self.save_interval_s:
            self.save()
        return k

    def save(self) -> None:
        """Write the stage to disk crash-safely: export to a temporary file in the same folder, then rename.

        Raises OSError (the previous save stays readable) when the export fails, e.g. on a full disk.
        """
        try:
            ok = self.stage.GetRootLayer().Export(str(self._tmp))
        except Exception as exc:  # noqa: BLE001 - pxr raises Tf.ErrorException
            ok = False
            reason = " ".join(str(exc).split())[:200]
        else:
            reason = "the USD library reported a failure"
        if not ok:
            try:
                self._tmp.unlink(missing_ok=True)
            except OSError:
                pass
            raise OSError(f"could not save the USD file {self.path} ({reason}; is the disk full?); "
                          f"the last complete save ({self._saved_frames} frames) is kept")  # fmt: skip
        os.replace(self._tmp, self.path)
        self._saved_frames = self.frame_count
        self._last_save = time.monotonic()

    _saved_frames = 0

    def close(self) -> None:
        self.save()


def load_colors(load: np.ndarray) -> np.ndarray:
    """(B, 3) float32 display colours of bond loads in [0, 1]: blue (slack) -> green -> yellow -> red (at failure)."""
    stops = np.array([[0.15, 0.25, 0.85], [0.1, 0.75, 0.35], [0.95, 0.85, 0.1], [0.9, 0.1, 0.1]], dtype=np.float64)
    x = np.clip(load, 0.0, 1.0) * (len(stops) - 1)
    i = np.minimum(x.astype(np.int64), len(stops) - 2)
    w = (x - i)[:, None]
    return ((1.0 - w) * stops[i] + w * stops[i + 1]).astype(np.float32)


def _prim_name(name: str) -> str:
    out = "".join(c if c.isalnum() or c == "_" else "_" for c in name)
    return out if out and not out[0].isdigit() else f"_{out}"


@dataclasses.dataclass
class UsdRun:
    """A run read back from USD.

    Attributes:
        time_codes: (F,) frame time codes.
        time_s: (F,) simulated time of each frame [s].
        node_pos_m: (F, N, 3) float32 positions [m].
        bond_intact: (F, B) bool intact flags.
        bond_strain: (F, B) float32 bond strains.
        bond_nodes: (B, 2) int32.
        facet_nodes: (F_facets, 3) int32.
        hole_indices: list of (frame) int arrays of broken facets.
        metadata: the layer's custom data (``run`` decoded from JSON).
        soil_pos_m: (F, P', 3) float32 positions of the soil particles written (every ``soil_every``-th), or None.
        soil_radius_m: (P',) their radii [m], or None.
        body_matrix: (F, B, 4, 4) world transforms of the bodies (x = M @ (y, 1)), or None.
        body_meshes: [(name, (V, 3) points as built, (T, 3) triangles)] of the bodies with a mesh (planes: their display quad, split).
    """

    time_codes: np.ndarray
    time_s: np.ndarray
    node_pos_m: np.ndarray
    bond_intact: np.ndarray
    bond_strain: np.ndarray
    bond_nodes: np.ndarray
    facet_nodes: np.ndarray
    hole_indices: list
    metadata: dict
    soil_pos_m: np.ndarray | None = None
    soil_radius_m: np.ndarray | None = None
    body_matrix: np.ndarray | None = None
    body_meshes: list = dataclasses.field(default_factory=list)

    @property
    def frame_count(self) -> int:
        return int(self.time_codes.size)


def find_usd(path) -> Path:
    """The USD file of a run: ``path`` itself, or the single .usd* file in a run folder."""
    p = Path(path)
    if p.is_dir():
        files = sorted(q for q in p.iterdir() if q.suffix in (".usd", ".usdc", ".usda") and not q.name.startswith("."))
        if not files:
            raise FileNotFoundError(f"no .usd/.usdc/.usda file in {p}")
        return files[0]
    if not p.exists():
        raise FileNotFoundError(f"{p} does not exist")
    return p


def read_run_usd(path) -> UsdRun:
    """Read a run written by :class:`UsdRunWriter` back into NumPy arrays (float32 positions exact)."""
    Gf, Sdf, Usd, UsdGeom, Vt = _pxr()
    from .errors import InputError

    path = find_usd(path)
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # noqa: BLE001 - pxr raises Tf.ErrorException for corrupt or truncated files
        reason = " ".join(str(exc).split())[:200]
        raise InputError(f"{path} is not a readable USD file (corrupt, truncated or not USD): {reason}") from None
    if stage is None:
        raise InputError(f"{path} is not a readable USD file")
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Run/Film"))
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Run/Bonds"))
    if not mesh or not curves:
        raise InputError(f"{path} is not a mulchwarp run (no /Run/Film mesh or /Run/Bonds curves)")
    points_attr = mesh.GetPointsAttr()
    codes = np.array(points_attr.GetTimeSamples(), dtype=np.float64)
    rate = stage.GetTimeCodesPerSecond()
    cpv = UsdGeom.PrimvarsAPI(curves.GetPrim())
    intact_attr = cpv.GetPrimvar("intact").GetAttr()
    strain_attr = cpv.GetPrimvar("strain").GetAttr()
    holes_attr = mesh.GetHoleIndicesAttr()
    pos = np.stack([np.array(points_attr.Get(t), dtype=np.float32) for t in codes]) if codes.size else np.zeros((0, 0, 3), np.float32)
    intact = np.stack([np.array(intact_attr.Get(t), dtype=np.int32) != 0 for t in codes]) if codes.size else np.zeros((0, 0), bool)
    strain = np.stack([np.array(strain_attr.Get(t), dtype=np.float32) for t in codes]) if codes.size else np.zeros((0, 0), np.float32)
    holes = [np.array(holes_attr.Get(t) or [], dtype=np.int32) for t in codes]
    meta = dict(stage.GetRootLayer().customLayerData)
    if "run" in meta:
        meta["run"] = json.loads(meta["run"])
    sim_attr = mesh.GetPrim().GetAttribute("mulchwarp:simulatedTime_s")
    if sim_attr and sim_attr.GetNumTimeSamples() == codes.size and codes.size:
        time_s = np.array([sim_attr.Get(t) for t in codes], dtype=np.float64)
    else:
        time_s = codes / rate  # files from before adaptive loading: the code is the simulated time x the rate
    soil_pos = soil_radius = None
    soil_prim = stage.GetPrimAtPath("/Run/Soil")
    if soil_prim:
        sp = UsdGeom.Points(soil_prim)
        soil_radius = 0.5 * np.array(sp.GetWidthsAttr().Get(), dtype=np.float64)
        sattr = sp.GetPointsAttr()
        soil_pos = np.stack([np.array(sattr.Get(t), dtype=np.float32).reshape(-1, 3) for t in codes]) if codes.size else np.zeros((0, len(soil_radius), 3), np.float32)
    body_matrix, body_meshes = None, []
    bodies_prim = stage.GetPrimAtPath("/Run/Bodies")
    if bodies_prim and codes.size:
        ops = [UsdGeom.Xformable(c).GetOrderedXformOps() for c in bodies_prim.GetChildren()]
        if ops and all(o for o in ops):
            body_matrix = np.stack([[np.array(o[0].Get(t), dtype=np.float64).T for o in ops] for t in codes])
        for c in bodies_prim.GetChildren():
            bm = UsdGeom.Mesh(stage.GetPrimAtPath(c.GetPath().AppendChild("Mesh")))
            if not bm:
                continue
            pts = np.array(bm.GetPointsAttr().Get(), dtype=np.float64).reshape(-1, 3)
            counts = np.array(bm.GetFaceVertexCountsAttr().Get(), dtype=np.int64)
            idx = np.array(bm.GetFaceVertexIndicesAttr().Get(), dtype=np.int64)
            tris, at = [], 0
            for n in counts:  # fan-split polygons (a plane's quad) into triangles
                tris += [(idx[at], idx[at + j], idx[at + j + 1]) for j in range(1, n - 1)]
                at += n
            body_meshes.append((c.GetName(), pts, np.array(tris, dtype=np.int64).reshape(-1, 3)))
    return UsdRun(
        body_matrix=body_matrix,
        body_meshes=body_meshes,
        soil_pos_m=soil_pos,
        soil_radius_m=soil_radius,
        time_codes=codes,
        time_s=time_s,
        node_pos_m=pos,
        bond_intact=intact,
        bond_strain=strain,
        bond_nodes=np.array(cpv.GetPrimvar("bondNodes").Get(), dtype=np.int32).reshape(-1, 2),
        facet_nodes=np.array(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int32).reshape(-1, 3),
        hole_indices=holes,
        metadata=meta,
    )


def describe_run(path) -> str:
    """Text summary of a run's USD: frames, time range, counts, broken counts at the last frame."""
    run = read_run_usd(path)
    lines = [f"file: {find_usd(path)}"]
    meta = run.metadata
    lines.append(f"mulchwarp {meta.get('mulchwarp_version', '?')}, warp {meta.get('warp_version', '?')}")
    if isinstance(meta.get("run"), dict) and "protocol" in meta["run"]:
        lines.append(f"protocol: {meta['run']['protocol']}")
    lines.append(f"frames: {run.frame_count}")
    if run.frame_count:
        lines.append(f"simulated time: {run.time_s[0]:.6g} .. {run.time_s[-1]:.6g} s")
    n_nodes = run.node_pos_m.shape[1] if run.frame_count else meta.get("node_count", 0)
    lines.append(f"nodes: {n_nodes}  bonds: {run.bond_nodes.shape[0]}  facets: {run.facet_nodes.shape[0]}" if n_nodes else "film: none")
    if run.soil_pos_m is not None:
        lines.append(f"soil: {meta.get('soil_particle_count', run.soil_radius_m.size)} particles ({run.soil_radius_m.size} written)")
    if run.frame_count and n_nodes:
        lines.append(f"broken at last frame: bonds {int((~run.bond_intact[-1]).sum())}  facets {int(run.hole_indices[-1].size)}")
    return "\n".join(lines)
