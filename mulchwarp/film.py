"""Film meshes: nodes, bonds (unique triangle edges) and PFacets (triangles).

A :class:`Film` is plain host data (NumPy, SI units). Build one with
:func:`rectangle_film` (the paper's Fig. 7 topologies) or :func:`film_from_mesh`
(any triangulated surface trimesh can load), cut slits with :meth:`Film.cut`
and select node groups (clamps) with :meth:`Film.nodes_where` /
:meth:`Film.nodes_in_box`.

Conventions for rectangles: x runs along the length L (the pull direction of
the tensile test, the machine direction MD), y across the width W (transverse
direction TD), z is the film normal; the film lies in z = 0 with a corner at
the origin.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .errors import InputError, require_finite_positive

TOPOLOGIES = ("symmetric", "asymmetric")

# Relative tolerances, scaled by the median edge length of the mesh.
_DEGENERATE_AREA_REL = 1e-8
_ZERO_LENGTH_REL = 1e-8
_DUPLICATE_REL = 1e-6


@dataclasses.dataclass(frozen=True, eq=False)
class Film:
    """A triangulated film: node positions [m], facets (triangles), bonds (unique edges).

    Attributes:
        node_pos_m: (N, 3) float64 rest positions [m].
        facet_nodes: (F, 3) int32 node indices of each PFacet (counter-clockwise seen from +z).
        bond_nodes: (B, 2) int32 node indices of each bond, ``i < j``, sorted.
        facet_bonds: (F, 3) int32 bond index of each facet edge (0-1, 1-2, 2-0).
        topology: "symmetric", "asymmetric" or "mesh".
        spacing_m: grid spacing u [m] for rectangles, else the median bond length.
    """

    node_pos_m: np.ndarray
    facet_nodes: np.ndarray
    bond_nodes: np.ndarray
    facet_bonds: np.ndarray
    topology: str
    spacing_m: float

    @classmethod
    def empty(cls) -> "Film":
        """A film with no nodes (a model of soil and bodies only)."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 2), np.int32), np.zeros((0, 3), np.int32), "none", 0.0)

    @property
    def node_count(self) -> int:
        return int(self.node_pos_m.shape[0])

    @property
    def bond_count(self) -> int:
        return int(self.bond_nodes.shape[0])

    @property
    def facet_count(self) -> int:
        return int(self.facet_nodes.shape[0])

    @property
    def facet_area_m2(self) -> np.ndarray:
        """(F,) area of each facet [m^2]."""
        p = self.node_pos_m[self.facet_nodes]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)

    @property
    def node_area_m2(self) -> np.ndarray:
        """(N,) tributary area of each node: one third of each incident facet [m^2]."""
        area = np.zeros(self.node_count)
        np.add.at(area, self.facet_nodes.ravel(), np.repeat(self.facet_area_m2 / 3.0, 3))
        return area

    @property
    def bond_length_m(self) -> np.ndarray:
        """(B,) rest length of each bond [m]."""
        p = self.node_pos_m
        return np.linalg.norm(p[self.bond_nodes[:, 1]] - p[self.bond_nodes[:, 0]], axis=1)

    @property
    def bounds_m(self) -> np.ndarray:
        """(2, 3) lower and upper corner of the axis-aligned bounding box [m]."""
        return np.stack([self.node_pos_m.min(axis=0), self.node_pos_m.max(axis=0)])

    def nodes_where(self, predicate: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Indices of the nodes whose rest position satisfies ``predicate(node_pos_m) -> bool mask``."""
        mask = np.asarray(predicate(self.node_pos_m), dtype=bool)
        if mask.shape != (self.node_count,):
            raise InputError(f"predicate must return a boolean mask of shape ({self.node_count},), got {mask.shape}")
        return np.flatnonzero(mask).astype(np.int32)

    def nodes_in_box(self, lo=(None, None, None), hi=(None, None, None), tol_m: float | None = None) -> np.ndarray:
        """Indices of the nodes with lo <= pos <= hi per axis (None: unbounded), within ``tol_m``.

        The default tolerance is 1e-6 of the spacing, so a box edge on a grid line includes it.
        """
        tol = 1e-6 * self.spacing_m if tol_m is None else float(tol_m)
        mask = np.ones(self.node_count, dtype=bool)
        for a in range(3):
            if lo[a] is not None:
                mask &= self.node_pos_m[:, a] >= lo[a] - tol
            if hi[a] is not None:
                mask &= self.node_pos_m[:, a] <= hi[a] + tol
        return np.flatnonzero(mask).astype(np.int32)

    def boundary_nodes(self) -> np.ndarray:
        """Indices of the nodes on the film boundary (on an edge used by a single facet)."""
        count = np.bincount(self.facet_bonds.ravel(), minlength=self.bond_count)
        return np.unique(self.bond_nodes[count == 1]).astype(np.int32)

    def cut(self, start_m, end_m, tol_m: float | None = None) -> Film:
        """Return a film with a slit along the segment start -> end (xy plane) [m].

        Nodes on the segment are duplicated so the facets on either side no longer
        share them; no bond crosses the slit afterwards. The end points split only
        where they lie on the film boundary (a slit from an edge); an interior end
        point is the crack tip and stays connected. Facets that the segment crosses
        without passing through their nodes are removed (cut along mesh lines to
        keep all the material). Bonds are rebuilt as the unique edges of the facets.
        """
        p0 = np.asarray(start_m, dtype=float)[:2]
        p1 = np.asarray(end_m, dtype=float)[:2]
        seg = p1 - p0
        seg_len = float(np.linalg.norm(seg))
        if not np.all(np.isfinite(np.r_[p0, p1])) or seg_len <= 0.0:
            raise InputError(f"cut needs two distinct finite end points, got start_m={start_m}, end_m={end_m}")
        tol = 1e-6 * self.spacing_m if tol_m is None else float(tol_m)
        t = seg / seg_len
        normal = np.array([-t[1], t[0]])
        rel = self.node_pos_m[:, :2] - p0
        side = rel @ normal
        along = rel @ t
        within = (along >= -tol) & (along <= seg_len + tol)
        on_line = (np.abs(side) <= tol) & within
        at_end = on_line & ((np.abs(along) <= tol) | (np.abs(along - seg_len) <= tol))
        boundary = np.zeros(self.node_count, dtype=bool)
        boundary[self.boundary_nodes()] = True
        split = on_line & (~at_end | boundary)
        if not split.any():
            raise InputError("cut does not pass through any node of the film; cut along mesh lines")
        facets = self.facet_nodes
        fside = side[facets]
        # Facets crossed by the segment (vertices strictly on both sides, crossing inside it).
        crossed = (fside.max(axis=1) > tol) & (fside.min(axis=1) < -tol)
        if crossed.any():
            centroid_along = along[facets].mean(axis=1)
            crossed &= (centroid_along > 0.0) & (centroid_along < seg_len)
        keep = ~crossed
        facets = facets[keep].copy()
        fside = fside[keep]
        below = fside.sum(axis=1) < 0.0  # facet lies on the negative side of the cut
        split_idx = np.flatnonzero(split)
        new_index = np.full(self.node_count, -1, dtype=np.int64)
        new_index[split_idx] = self.node_count + np.arange(split_idx.size)
        pos = np.vstack([self.node_pos_m, self.node_pos_m[split_idx]])
        for c in range(3):
            sel = below & split[facets[:, c]]
            facets[sel, c] = new_index[facets[sel, c]]
        # The split nodes coincide with their originals on purpose.
        return _film_from_arrays(pos, facets, self.topology, self.spacing_m, drop_unused=True, check_duplicates=False)

    def punch(self, center_m, radius_m: float) -> Film:
        """Return a film with a round hole: the facets whose centroid lies within ``radius_m`` of ``center_m`` (xy plane) removed.

        Nodes left without a facet go too; bonds are rebuilt as the unique edges of the facets left.
        """
        c = np.asarray(center_m, dtype=float).reshape(-1)[:2]
        require_finite_positive("radius_m", radius_m, "m")
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise InputError(f"punch needs a finite centre (x, y) [m], got center_m={center_m!r}")
        centroid = self.node_pos_m[self.facet_nodes].mean(axis=1)[:, :2]
        keep = np.linalg.norm(centroid - c, axis=1) > radius_m
        if keep.all():
            raise InputError(f"a hole of radius {radius_m:g} m at {c.tolist()} removes no facet; make it larger than a cell or move it onto the film")
        if not keep.any():
            raise InputError(f"a hole of radius {radius_m:g} m at {c.tolist()} removes the whole film")
        return _film_from_arrays(self.node_pos_m, self.facet_nodes[keep], self.topology, self.spacing_m, drop_unused=True, check_duplicates=False)

    def to_trimesh(self):
        """This film as a ``trimesh.Trimesh`` (rest positions)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.node_pos_m.copy(), faces=self.facet_nodes.copy(), process=False)


def rectangle_film(width_m: float, length_m: float, spacing_m: float, topology: str = "symmetric") -> Film:
    """Rectangular film W x L [m] on a square grid of spacing u [m], topology as the paper's Fig. 7.

    ``symmetric``: a centre node in every square joined to its 4 corners (4 triangles per square).
    ``asymmetric``: one diagonal per square (2 triangles per square).
    W and L must be whole multiples of u (within 1e-9 relative), and at least one cell.
    """
    width_m = require_finite_positive("width_m", width_m, "m")
    length_m = require_finite_positive("length_m", length_m, "m")
    spacing_m = require_finite_positive("spacing_m", spacing_m, "m")
    if topology not in TOPOLOGIES:
        raise InputError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")
    ny = _cells("width_m", width_m, spacing_m)
    nx = _cells("length_m", length_m, spacing_m)
    check_film_size(nx, ny, topology, width_m, length_m, spacing_m)
    ix, iy = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    grid = np.stack([ix.ravel() * spacing_m, iy.ravel() * spacing_m, np.zeros(ix.size)], axis=1)

    def gid(i, j):
        return i * (ny + 1) + j

    ci, cj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    ci, cj = ci.ravel(), cj.ravel()
    a, b, c, d = gid(ci, cj), gid(ci + 1, cj), gid(ci + 1, cj + 1), gid(ci, cj + 1)  # CCW corners
    if topology == "symmetric":
        centre = grid.shape[0] + np.arange(ci.size)
        cpos = np.stack([(ci + 0.5) * spacing_m, (cj + 0.5) * spacing_m, np.zeros(ci.size)], axis=1)
        pos = np.vstack([grid, cpos])
        facets = np.concatenate(
            [np.stack([a, b, centre], 1), np.stack([b, c, centre], 1), np.stack([c, d, centre], 1), np.stack([d, a, centre], 1)]
        )
    else:
        pos = grid
        facets = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return _film_from_arrays(pos, facets, topology, spacing_m)


# Bytes per node and per bond of a model (host copies, device arrays, one State, solver buffers).
BYTES_PER_NODE = 400
BYTES_PER_BOND = 220


def aged_film(film: Film, holes: int = 0, hole_diameter_m: float = 3e-3, cuts: int = 0, cut_length_m: float = 5e-3, seed: int = 0,
              region_m=None) -> Film:  # fmt: skip
    """A weathered residual film: ``holes`` round holes and ``cuts`` straight slits at random places (seeded).

    Holes (:meth:`Film.punch`) of ``hole_diameter_m`` have their centres in ``region_m`` =
    ((x0, y0), (x1, y1)) (default: the film's bounds) at least a radius inside it. Slits
    (:meth:`Film.cut`) run along mesh lines, along x or y at random, ``cut_length_m`` rounded to
    whole cells, from a random node inside the region; their ends stay connected (crack tips).
    """
    for name, n in (("holes", holes), ("cuts", cuts)):
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 0:
            raise InputError(f"{name} must be a whole number >= 0, got {n!r}")
    rng = np.random.default_rng(seed)
    lo, hi = (np.asarray(film.bounds_m[0][:2]), np.asarray(film.bounds_m[1][:2])) if region_m is None else \
        (np.asarray(region_m[0], float), np.asarray(region_m[1], float))  # fmt: skip
    out = film
    if holes:
        r = require_finite_positive("hole_diameter_m", hole_diameter_m, "m") / 2.0
        if np.any(hi - lo <= 2.0 * r):
            raise InputError(f"hole_diameter_m ({hole_diameter_m:g} m) must be smaller than the region it is punched in ({(hi - lo).tolist()} m)")
        for _ in range(int(holes)):
            out = out.punch(lo + r + rng.random(2) * (hi - lo - 2.0 * r), r)
    if cuts:
        length = require_finite_positive("cut_length_m", cut_length_m, "m")
        cells = max(1, int(round(length / film.spacing_m)))
        length = cells * film.spacing_m
        for _ in range(int(cuts)):
            axis = int(rng.integers(2))
            if hi[axis] - lo[axis] <= length:
                raise InputError(f"cut_length_m ({cut_length_m:g} m) must be shorter than the region it is cut in ({(hi - lo).tolist()} m)")
            p = out.node_pos_m[:, :2]
            room = np.all(p >= lo, axis=1) & np.all(p <= hi, axis=1) & (p[:, axis] + length <= hi[axis] + 1e-9 * length)
            start = p[rng.choice(np.flatnonzero(room))]
            end = start.copy()
            end[axis] += length
            out = out.cut(start, end)
    return out


def film_size_estimate(nodes: int, bonds: int) -> int:
    """Bytes a film of this size needs, roughly (host and device copies, one State)."""
    return int(nodes) * BYTES_PER_NODE + int(bonds) * BYTES_PER_BOND


def available_memory_bytes() -> int:
    """Physical memory of this machine [bytes] (a large number when unknown)."""
    import os

    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 1 << 40


def check_film_size(nx: int, ny: int, topology: str, width_m: float, length_m: float, spacing_m: float) -> None:
    """Refuse, before allocating anything, a rectangle whose model would not fit in half the memory."""
    cells = nx * ny
    nodes = (nx + 1) * (ny + 1) + (cells if topology == "symmetric" else 0)
    bonds = nx * (ny + 1) + ny * (nx + 1) + (4 * cells if topology == "symmetric" else cells)
    need, have = film_size_estimate(nodes, bonds), available_memory_bytes()
    if need > 0.5 * have or nodes >= 2**31 - 1:
        raise InputError(
            f"a {width_m:g} x {length_m:g} m film at spacing {spacing_m:g} m has {nodes:,} nodes and {bonds:,} bonds, "
            f"about {need / 2**30:.3g} GiB, more than half of this machine's {have / 2**30:.3g} GiB; "
            "use a smaller film (--width-mm, --length-mm) or a larger --spacing-mm"
        )


def film_from_mesh(mesh, topology_name: str = "mesh") -> Film:
    """Film from a triangulated surface: a ``trimesh.Trimesh`` or a path trimesh can load (OBJ, STL, PLY, ...).

    Nodes are the vertices, facets the faces, bonds the unique edges. STL files store
    every triangle separately: their coincident vertices are merged (and the count logged).
    The mesh is validated (finite coordinates, no degenerate or duplicate faces, no
    zero-length or non-manifold edges, no duplicate or unused vertices) and an error names
    what to fix; a closed surface (no boundary) gets a warning.
    """
    import logging

    import trimesh

    log = logging.getLogger(__name__)
    if isinstance(mesh, (str, Path)):
        path = Path(mesh)
        if not path.is_file():
            raise InputError(f"mesh file {str(path)!r} does not exist (or is not a file)")
        suffix = path.suffix.lower().lstrip(".")
        formats = sorted(trimesh.available_formats())
        if suffix not in formats:
            raise InputError(f"mesh file {path.name!r}: unknown format {suffix!r}; trimesh reads {', '.join(formats)}")
        try:
            mesh = trimesh.load(str(path), force="mesh", process=False)
        except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds for bad files
            reason = " ".join(str(exc).split())[:200] or type(exc).__name__
            raise InputError(f"mesh file {path}: trimesh could not read it as {suffix.upper()} ({type(exc).__name__}: {reason})") from None
        if isinstance(mesh, trimesh.Trimesh) and suffix == "stl":
            before = len(mesh.vertices)
            mesh.merge_vertices()
            if len(mesh.vertices) < before:
                log.info("mesh file %s: merged %d coincident vertices (STL stores each triangle separately)", path.name,
                         before - len(mesh.vertices))  # fmt: skip
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(f"mesh must be a trimesh.Trimesh or a path to a triangle mesh, got {type(mesh).__name__}")
    pos = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise InputError(f"mesh must have triangular faces, got faces of shape {faces.shape}")
    return _film_from_arrays(pos, faces, topology_name, spacing_m=None)


def _cells(name: str, size_m: float, spacing_m: float) -> int:
    n = size_m / spacing_m
    cells = int(round(n))
    if cells < 1:
        raise InputError(f"{name} = {size_m:g} m is smaller than one cell (spacing_m = {spacing_m:g} m); use {name} >= spacing_m")
    if abs(n - cells) > 1e-9 * max(n, 1.0):
        lo, hi = max(1, int(np.floor(n))), int(np.ceil(n))
        raise InputError(
            f"{name} = {size_m:g} m is not a whole number of cells of spacing_m = {spacing_m:g} m "
            f"({n:.6g} cells); use {name} = {lo * spacing_m:g} or {hi * spacing_m:g} m, or a spacing that divides it"
        )
    return cells


def _film_from_arrays(
    pos, facets, topology: str, spacing_m: float | None, drop_unused: bool = False, check_duplicates: bool = True
) -> Film:
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    facets = np.asarray(facets, dtype=np.int64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise InputError(f"node positions must have shape (N, 3), got {pos.shape}")
    bad = ~np.isfinite(pos).all(axis=1)
    if bad.any():
        raise InputError(f"node positions must be finite: {int(bad.sum())} vertices have NaN/inf (first index {int(np.flatnonzero(bad)[0])})")
    if facets.size == 0:
        raise InputError("film has no facets")
    if facets.min() < 0 or facets.max() >= pos.shape[0]:
        raise InputError(f"facet indices must be in [0, {pos.shape[0] - 1}]")
    rep = (facets[:, 0] == facets[:, 1]) | (facets[:, 1] == facets[:, 2]) | (facets[:, 0] == facets[:, 2])
    if rep.any():
        raise InputError(f"degenerate facets: {int(rep.sum())} triangles repeat a vertex (first facet {int(np.flatnonzero(rep)[0])})")
    used = np.zeros(pos.shape[0], dtype=bool)
    used[facets.ravel()] = True
    if not used.all():
        if drop_unused:
            remap = np.cumsum(used) - 1
            pos, facets = pos[used], remap[facets]
        else:
            raise InputError(f"{int((~used).sum())} vertices belong to no facet (first {int(np.flatnonzero(~used)[0])}); remove unused vertices")
    same = np.unique(np.sort(facets, axis=1), axis=0, return_index=True, return_counts=True)
    if (same[2] > 1).any():
        raise InputError(f"duplicate facets: {int((same[2] > 1).sum())} triangles appear more than once (they would add mass twice); "
                         "remove the repeated faces")  # fmt: skip
    edges = np.sort(facets[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    bonds, inverse, per_edge = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    facet_bonds = inverse.reshape(-1, 3)
    if topology == "mesh" and not (per_edge == 1).any():
        import logging

        logging.getLogger(__name__).warning("the mesh is a closed surface (no boundary edges); a film is normally an open sheet")
    lengths = np.linalg.norm(pos[bonds[:, 1]] - pos[bonds[:, 0]], axis=1)
    scale = float(np.median(lengths))
    if not scale > 0.0:
        raise InputError("film edges have zero median length; node positions coincide")
    short = lengths <= _ZERO_LENGTH_REL * scale
    if short.any():
        b = int(np.flatnonzero(short)[0])
        raise InputError(f"zero-length edges: {int(short.sum())} edges (first joins nodes {bonds[b, 0]} and {bonds[b, 1]}); merge duplicate vertices")
    p = pos[facets]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    degenerate = area <= _DEGENERATE_AREA_REL * scale**2
    if degenerate.any():
        raise InputError(
            f"degenerate facets: {int(degenerate.sum())} triangles have (near) zero area (first facet {int(np.flatnonzero(degenerate)[0])})"
        )
    if check_duplicates:
        _check_duplicates(pos, _DUPLICATE_REL * scale)
    if (per_edge > 2).any():
        b = int(np.flatnonzero(per_edge > 2)[0])
        raise InputError(f"non-manifold edges: {int((per_edge > 2).sum())} edges are shared by more than two triangles (first joins "
                         f"nodes {bonds[b, 0]} and {bonds[b, 1]}); a film is a surface, split the sheets")  # fmt: skip
    return Film(
        node_pos_m=pos,
        facet_nodes=facets.astype(np.int32),
        bond_nodes=bonds.astype(np.int32),
        facet_bonds=facet_bonds.astype(np.int32),
        topology=topology,
        spacing_m=float(spacing_m) if spacing_m is not None else scale,
    )


def _check_duplicates(pos: np.ndarray, tol: float) -> None:
    from scipy.spatial import cKDTree

    pairs = cKDTree(pos).query_pairs(tol, output_type="ndarray")
    if len(pairs):
        i, j = (int(v) for v in pairs[0])
        raise InputError(
            f"duplicate vertices: {len(pairs)} pairs coincide within {tol:.3g} m (first: nodes {i} and {j}); "
            "merge them (trimesh: mesh.merge_vertices())"
        )
