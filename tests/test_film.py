"""Film builder: topologies, masses, cuts, node groups, mesh loading, validation errors."""

import numpy as np
import pytest
import trimesh

import mulchwarp as mw


def test_symmetric_paper_strip_counts_and_areas():
    """Paper strip 20 x 60 mm, u = 1 mm, symmetric: 21x61 + 20x60 nodes, 4 facets and 6 new bonds per square."""
    film = mw.rectangle_film(0.02, 0.06, 1e-3, "symmetric")
    assert film.node_count == 21 * 61 + 20 * 60
    assert film.facet_count == 4 * 20 * 60
    assert film.bond_count == 20 * 61 + 21 * 60 + 4 * 20 * 60
    np.testing.assert_allclose(film.facet_area_m2, 0.25e-6)
    np.testing.assert_allclose(film.node_area_m2.sum(), 0.02 * 0.06, rtol=1e-12)
    lengths = np.sort(np.unique(np.round(film.bond_length_m / 1e-3, 9)))
    np.testing.assert_allclose(lengths, [np.sqrt(0.5), 1.0])
    # CCW facets: normals along +z
    p = film.node_pos_m[film.facet_nodes]
    assert np.all(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2] > 0)


def test_asymmetric_counts():
    """Asymmetric lattice: one diagonal per square, 2 facets per square."""
    film = mw.rectangle_film(0.004, 0.006, 1e-3, "asymmetric")
    assert film.node_count == 5 * 7
    assert film.facet_count == 2 * 4 * 6
    assert film.bond_count == 4 * 7 + 5 * 6 + 4 * 6


def test_model_mass_is_density_thickness_area():
    """Lumped node masses sum to rho D W L; node radius is D/2."""
    film = mw.rectangle_film(0.004, 0.012, 1e-3)
    mat = mw.FilmMaterial(thickness_m=2e-5, density_kg_m3=900.0)
    model = mw.ModelBuilder(film, mat, mw.ElasticBond(40.0)).finalize("cpu")
    np.testing.assert_allclose(model.total_mass_kg, 900.0 * 2e-5 * 0.004 * 0.012, rtol=1e-12)
    assert model.node_radius_m == 1e-5


def test_cut_separates_the_slit_and_keeps_the_tip():
    """After a cut no bond joins the two sides along the slit, nodes are split, the crack tip stays shared."""
    film = mw.rectangle_film(0.01, 0.02, 1e-3)
    cut = film.cut((0.0, 0.005), (0.008, 0.005))
    assert cut.node_count == film.node_count + 8  # 9 nodes on the slit x = 0..8 mm; tip at 8 mm stays
    np.testing.assert_allclose(cut.node_area_m2.sum(), 0.01 * 0.02, rtol=1e-12)
    # Every facet on the slit line uses nodes from its own side only: connectivity across the slit is gone.
    p = cut.node_pos_m
    side = np.sign(p[cut.facet_nodes, 1].mean(axis=1) - 0.005)
    node_side = {}
    for f, tri in enumerate(cut.facet_nodes):
        if p[tri, 0].max() <= 0.008 - 1e-9:
            for v in tri:
                node_side.setdefault(v, set()).add(side[f])
    assert all(len(s) == 1 for s in node_side.values())
    # Each slit node has a twin at the same place
    on = np.flatnonzero((np.abs(p[:, 1] - 0.005) < 1e-12) & (p[:, 0] < 0.008 - 1e-9))
    assert on.size == 16
    # The tip node is shared by facets of both sides
    tip = np.flatnonzero((np.abs(p[:, 0] - 0.008) < 1e-12) & (np.abs(p[:, 1] - 0.005) < 1e-12))
    assert tip.size == 1
    tip_sides = {side[f] for f in np.flatnonzero((cut.facet_nodes == tip[0]).any(axis=1))}
    assert tip_sides == {-1.0, 1.0}


def test_node_groups():
    """nodes_in_box and nodes_where select the expected rows."""
    film = mw.rectangle_film(0.004, 0.012, 1e-3)
    left = film.nodes_in_box(hi=(0.0, None, None))
    assert left.size == 5 and np.all(film.node_pos_m[left, 0] == 0.0)
    low = film.nodes_where(lambda p: p[:, 1] <= 0.0)
    assert low.size == 13
    with pytest.raises(mw.InputError, match="predicate"):
        film.nodes_where(lambda p: p[:5, 0] > 0)


def test_mesh_from_file_roundtrip(tmp_path):
    """A triangulated surface trimesh can load becomes a film: vertices -> nodes, faces -> facets, edges -> bonds."""
    src = mw.rectangle_film(0.003, 0.004, 1e-3, "asymmetric").to_trimesh()
    path = tmp_path / "film.ply"
    src.export(path)
    film = mw.film_from_mesh(path)
    assert film.node_count == len(src.vertices)
    assert film.facet_count == len(src.faces)
    assert film.bond_count == len(src.edges_unique)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(width_m=-0.02, length_m=0.06, spacing_m=1e-3), "width_m"),
        (dict(width_m=0.02, length_m=float("nan"), spacing_m=1e-3), "length_m"),
        (dict(width_m=0.0005, length_m=0.06, spacing_m=1e-3), "width_m .* smaller than one cell"),
        (dict(width_m=0.0205, length_m=0.06, spacing_m=1e-3), "width_m .* not a whole number"),
        (dict(width_m=0.02, length_m=0.06, spacing_m=0.0), "spacing_m"),
        (dict(width_m=0.02, length_m=0.06, spacing_m=1e-3, topology="hexagonal"), "topology"),
    ],
)
def test_rectangle_bad_input(kwargs, match):
    """Bad rectangle inputs raise InputError naming the parameter."""
    with pytest.raises(mw.InputError, match=match):
        mw.rectangle_film(**kwargs)


def _mesh(vertices, faces):
    return trimesh.Trimesh(vertices=np.asarray(vertices, float), faces=np.asarray(faces), process=False)


def test_mesh_validation_errors():
    """Non-finite coordinates, degenerate faces, duplicate vertices, unused vertices each get a clear error."""
    good = [[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0], [1e-3, 1e-3, 0]]
    faces = [[0, 1, 2], [1, 3, 2]]
    mw.film_from_mesh(_mesh(good, faces))
    bad = [list(v) for v in good]
    bad[3][0] = float("nan")
    with pytest.raises(mw.InputError, match="finite"):
        mw.film_from_mesh(_mesh(bad, faces))
    with pytest.raises(mw.InputError, match="degenerate"):
        mw.film_from_mesh(_mesh(good + [[2e-3, 0, 0]], faces + [[0, 1, 4]]))  # collinear
    with pytest.raises(mw.InputError, match="zero-length|duplicate"):
        mw.film_from_mesh(_mesh(good + [[1e-3, 1e-3, 0]], faces + [[1, 4, 2]]))
    with pytest.raises(mw.InputError, match="no facet"):
        mw.film_from_mesh(_mesh(good + [[5e-3, 5e-3, 0]], faces))
    with pytest.raises(mw.InputError, match="repeat a vertex"):
        mw.film_from_mesh(_mesh(good, [[0, 1, 1], [1, 3, 2]]))
    with pytest.raises(mw.InputError, match="does not exist"):
        mw.film_from_mesh("/nonexistent/film.obj")


def test_material_and_bond_law_errors():
    """Material and bond-law inputs out of range raise InputError naming the parameter."""
    with pytest.raises(mw.InputError, match="thickness_m"):
        mw.FilmMaterial(thickness_m=-1e-5)
    with pytest.raises(mw.InputError, match="stiffness_N_m"):
        mw.ElasticBond(stiffness_N_m=float("nan"))
    with pytest.raises(mw.InputError, match="break_force_N"):
        mw.ElasticBond(stiffness_N_m=40.0, break_force_N=0.0)
    with pytest.raises(mw.InputError, match="hardening_stiffness_N_m"):
        mw.ElastoplasticBond(stiffness_N_m=40.0, yield_force_N=0.01, hardening_stiffness_N_m=50.0)
    film = mw.rectangle_film(0.002, 0.002, 1e-3)
    b = mw.ModelBuilder(film, mw.FilmMaterial(), mw.ElasticBond(40.0))
    with pytest.raises(mw.InputError, match="no nodes"):
        b.add_clamp("empty", [])
    b.add_clamp("a", [0, 1])
    with pytest.raises(mw.InputError, match="overlap"):
        b.add_clamp("b", [1, 2])
    with pytest.raises(mw.InputError, match="axes"):
        b.add_clamp("c", [3], axes="xw")


def test_a_punched_hole_removes_the_facets_inside_it_and_nothing_else():
    film = mw.rectangle_film(0.02, 0.03, 1e-3)
    r = 3e-3
    holed = film.punch((0.015, 0.01), r)
    centroid = holed.node_pos_m[holed.facet_nodes].mean(axis=1)[:, :2]
    assert np.linalg.norm(centroid - [0.015, 0.01], axis=1).min() > r
    removed = film.facet_area_m2.sum() - holed.facet_area_m2.sum()
    assert removed == pytest.approx(np.pi * r * r, rel=0.1)  # a disc, to the cell
    np.testing.assert_allclose(holed.node_area_m2.sum(), holed.facet_area_m2.sum(), rtol=1e-12)  # no node without a facet
    with pytest.raises(mw.InputError, match="removes no facet"):
        film.punch((0.5, 0.5), r)


def test_an_aged_film_has_its_holes_and_slits_in_the_region_seeded():
    from mulchwarp.film import aged_film

    film = mw.rectangle_film(0.03, 0.05, 1e-3)
    region = ((0.0, 0.005), (0.05, 0.025))
    slit = aged_film(film, cuts=1, cut_length_m=6e-3, seed=3, region_m=region)
    # a slit keeps all the material; its 5 inner nodes are split (the two ends are crack tips)
    np.testing.assert_allclose(slit.facet_area_m2.sum(), film.facet_area_m2.sum(), rtol=1e-12)
    assert slit.node_count == film.node_count + 5
    p = slit.node_pos_m
    _, first, counts = np.unique(np.round(p / 1e-7).astype(np.int64), axis=0, return_index=True, return_counts=True)
    twins = p[first[counts > 1]]
    assert len(twins) == 5 and np.all(twins[:, 1] >= 0.005) and np.all(twins[:, 1] <= 0.025)
    holed = aged_film(film, holes=3, hole_diameter_m=4e-3, seed=3, region_m=region)
    gone = film.facet_area_m2.sum() - holed.facet_area_m2.sum()
    assert 0 < gone <= 3 * np.pi * 2e-3**2 * 1.1
    kept = holed.node_pos_m
    assert kept[:, 1].min() == 0.0 and kept[:, 1].max() == pytest.approx(0.03)  # the edges outside the region are whole
    # many holes and slits in a narrow band: every removed facet and every split node lies in the band
    band = ((0.0, 0.01), (0.05, 0.02))
    many = aged_film(film, holes=6, hole_diameter_m=3e-3, cuts=4, cut_length_m=4e-3, seed=5, region_m=band)
    key = {tuple(t) for t in np.round(many.node_pos_m[many.facet_nodes].mean(axis=1) / 1e-7).astype(np.int64).tolist()}
    c = film.node_pos_m[film.facet_nodes].mean(axis=1)
    lost = np.array([tuple(t) not in key for t in np.round(c / 1e-7).astype(np.int64).tolist()])  # facets by their centroid
    assert lost.any() and np.all((c[lost, 1] > 0.01) & (c[lost, 1] < 0.02))
    _, first, counts = np.unique(np.round(many.node_pos_m / 1e-7).astype(np.int64), axis=0, return_index=True, return_counts=True)
    split = many.node_pos_m[first[counts > 1]]
    assert split.size and np.all((split[:, 1] >= 0.01 - 1e-9) & (split[:, 1] <= 0.02 + 1e-9))
    again = aged_film(film, holes=3, hole_diameter_m=4e-3, seed=3, region_m=region)
    np.testing.assert_array_equal(again.facet_nodes, holed.facet_nodes)
    other = aged_film(film, holes=3, hole_diameter_m=4e-3, seed=4, region_m=region)
    assert other.facet_count != holed.facet_count or not np.array_equal(other.facet_nodes, holed.facet_nodes)
    with pytest.raises(mw.InputError, match="holes"):
        aged_film(film, holes=-1)
