"""Mesh loading and validation (pipeline step 1)."""

import numpy as np
import pytest
from shapes import grid, tetrahedron, write_obj, write_off

from ltmg_core import MeshError, clean_mesh, read_mesh
from ltmg_core.mesh import (
    _drop_duplicate_faces,
    face_components,
    face_normals,
    mesh_area,
    orient_faces,
    subdivide_midpoint,
)


def signed_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def test_tetrahedron_is_oriented_outward_even_when_given_inside_out():
    V, F = tetrahedron()
    F_bad = F[:, ::-1].copy()
    F_bad[1] = F[1]  # one face consistent with the original, three flipped
    V2, F2, rep = clean_mesh(V, F_bad)
    assert signed_volume(V2, F2) > 0
    assert rep.orientable
    # every edge is traversed once in each direction
    he = np.vstack([F2[:, [0, 1]], F2[:, [1, 2]], F2[:, [2, 0]]])
    assert len({tuple(e) for e in he}) == len(he)


def test_quads_are_triangulated_and_unreferenced_vertices_dropped(tmp_path):
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]], float)  # vertex 4 unused
    path = tmp_path / "quad.obj"
    write_obj(path, V, [], quads=[[0, 1, 2, 3]])
    V2, F2, rep = read_mesh(path)
    assert F2.shape == (2, 3)
    assert len(V2) == 4 and rep.n_unreferenced_vertices == 1 and rep.n_polygons_triangulated == 1
    assert mesh_area(V2, F2) == pytest.approx(1.0)


@pytest.mark.parametrize("ext", [".obj", ".off", ".ply", ".stl"])
def test_every_format_reads_the_same_surface(tmp_path, ext):
    V, F = grid(5)
    path = tmp_path / ("g" + ext)
    if ext == ".obj":
        write_obj(path, V, F)
    elif ext == ".off":
        write_off(path, V, F)
    elif ext == ".ply":
        with open(path, "w") as fh:
            fh.write(f"ply\nformat ascii 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\n"
                     f"property float z\nelement face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
            for v in V:
                fh.write(f"{v[0]} {v[1]} {v[2]}\n")
            for f in F:
                fh.write("3 " + " ".join(map(str, f)) + "\n")
    else:  # ASCII STL: a triangle soup that must be welded back together
        N = face_normals(V, F)
        with open(path, "w") as fh:
            fh.write("solid g\n")
            for f, n in zip(F, N, strict=True):
                fh.write(f"facet normal {n[0]} {n[1]} {n[2]}\nouter loop\n")
                for i in f:
                    fh.write(f"vertex {V[i][0]} {V[i][1]} {V[i][2]}\n")
                fh.write("endloop\nendfacet\n")
            fh.write("endsolid g\n")
    V2, F2, rep = read_mesh(path)
    assert len(V2) == 25 and len(F2) == 32
    assert mesh_area(V2, F2) == pytest.approx(1.0, rel=1e-6)
    assert rep.n_components == 1


def test_nan_vertices_are_rejected_with_the_file_name(tmp_path):
    V, F = tetrahedron()
    V[2, 1] = np.nan
    path = tmp_path / "nan.obj"
    write_obj(path, V, F)
    with pytest.raises(MeshError, match=r"nan\.obj: .*NaN"):
        read_mesh(path)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "empty"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
        ("this is not a mesh\n", "cannot be read|no faces"),
    ],
)
def test_unusable_files_give_a_clear_error(tmp_path, content, message):
    path = tmp_path / "bad.obj"
    path.write_text(content)
    with pytest.raises(MeshError, match=message):
        read_mesh(path)


def test_missing_file_and_unknown_extension(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        read_mesh(tmp_path / "nope.obj")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(MeshError, match="unsupported mesh format"):
        read_mesh(tmp_path / "x.xyz")


def test_largest_component_is_kept_with_a_warning(caplog):
    V1, F1 = grid(11)                 # area 1
    V2, F2 = tetrahedron()            # area sqrt(3) ~ 1.73 -> the larger one
    V = np.vstack([V1, V2 + 10.0])
    F = np.vstack([F1, F2 + len(V1)])
    with caplog.at_level("INFO"):
        Vc, Fc, rep = clean_mesh(V, F)
    assert rep.n_components == 2 and len(Vc) == 4 and len(Fc) == 4
    # The warning is the report's (the CLI and the app show it with the file's name); logged at
    # INFO only, so that a --jobs worker does not print it a second time, bare.
    assert "2 connected components" in rep.warnings[0]
    assert [r.levelname for r in caplog.records if "connected components" in r.message] == ["INFO"]
    # The dropped part is kept apart, re-indexed: landmarks placed on it can be told as such.
    Vd, Fd = rep.dropped_parts
    np.testing.assert_array_equal(Vd, V1)
    np.testing.assert_array_equal(Fd, F1)


def test_degenerate_and_duplicate_faces_are_dropped():
    V, F = tetrahedron()
    F = np.vstack([F, [[0, 0, 1]], F[:1]])
    _, F2, rep = clean_mesh(V, F)
    assert len(F2) == 4 and rep.n_degenerate_faces == 1


@pytest.mark.parametrize("n_vertices", [1000, 3_000_000])  # one key per face; rows beyond 2M vertices
def test_duplicate_faces_are_the_repeats_of_three_corners_in_any_order(n_vertices):
    rng = np.random.default_rng(1)
    F = rng.integers(0, n_vertices, size=(3000, 3))
    repeats = rng.choice(3000, 500)
    F = np.vstack([F, F[repeats][:, [1, 2, 0]], F[repeats[:100]][:, ::-1], [[0, 1, 2], [2, 1, 0]]])
    kept = _drop_duplicate_faces(F)
    # Brute force: each face kept unless the same corner set came before it.
    seen, expected = set(), []
    for f in F:
        key = tuple(sorted(f))
        if key not in seen:
            seen.add(key)
            expected.append(f)
    np.testing.assert_array_equal(kept, np.array(expected))


def test_components_are_joined_through_a_shared_vertex_not_only_an_edge():
    # Two triangles touching at vertex 2, and a third apart: two components.
    F = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7]])
    labels = face_components(F, 8)
    assert labels[0] == labels[1] != labels[2]


def test_orient_faces_on_a_large_grid_is_consistent():
    V, F = grid(60)
    F = F.copy()
    rng = np.random.default_rng(1)
    flip = rng.random(len(F)) < 0.5
    F[flip] = F[flip][:, ::-1]
    F2, _, orientable = orient_faces(V, F)
    assert orientable
    normals = face_normals(V, F2)
    assert np.all(np.abs(normals[:, 2] - normals[0, 2]) < 1e-9)


def test_midpoint_subdivision_keeps_the_shape():
    V, F = tetrahedron()
    V2, F2 = subdivide_midpoint(V, F)
    assert len(F2) == 16 and len(V2) == 10
    assert mesh_area(V2, F2) == pytest.approx(mesh_area(V, F))


OBJ_VARIANTS = {
    "plain": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.5\nf 1 2 3\nf 2 4 3\n",
    "slashes and other records": "# cube part\nmtllib a.mtl\nv 0 0 0\nvt 0 0\nv 1 0 0\nvn 0 0 1\nv 0 1 0\n"
                                 "v 1 1 0.5\ns off\nf 1/1/1 2/1/1 3/1/1\nf 2//1 4//1 3//1\n",
    "crlf": "v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nv 1 1 0.5\r\nf 1 2 3\r\nf 2 4 3\r\n",
    "relative indices": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0.5\nf 2 4 3\n",
    "a quad": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.5\nf 1 2 4 3\n",
    "vertex colours": "v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\nv 1 1 0.5 1 0 0\nf 1 2 3\nf 2 4 3\n",
}
OFF_VARIANTS = {
    "plain": "OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0.5\n3 0 1 2\n3 1 3 2\n",
    "counts on the first line": "OFF 4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0.5\n3 0 1 2\n3 1 3 2\n",
    "comments": "OFF\n# made by hand\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0.5 # top\n3 0 1 2\n3 1 3 2\n",
    "face colours": "OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0.5\n3 0 1 2 255 0 0\n3 1 3 2 0 255 0\n",
    "a quad": "OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0.5\n4 0 1 3 2\n",
}


@pytest.mark.parametrize("ext, name", [(".obj", k) for k in OBJ_VARIANTS] + [(".off", k) for k in OFF_VARIANTS])
def test_bulk_and_line_by_line_readers_agree(ext, name, monkeypatch):
    # The bulk readers take the common files (triangles, no extras) and give the rest to the
    # line-by-line readers; either way the same arrays come out.
    import ltmg_core.mesh_io as mio

    text = (OBJ_VARIANTS if ext == ".obj" else OFF_VARIANTS)[name]
    read, bulk = (mio._read_obj, mio._read_obj_triangles) if ext == ".obj" else (mio._read_off, mio._read_off_triangles)
    common = name in ("plain", "slashes and other records", "crlf", "counts on the first line")
    assert (bulk(text) is not None) == common
    V_bulk, P_bulk = read(text)
    monkeypatch.setattr(mio, "_read_obj_triangles", lambda text: None)
    monkeypatch.setattr(mio, "_read_off_triangles", lambda text: None)
    V_line, P_line = read(text)
    np.testing.assert_array_equal(V_bulk, V_line)
    assert np.asarray(P_bulk).tolist() == [list(p) for p in P_line]


def test_orientation_is_kept_across_an_edge_where_two_closed_parts_touch():
    # Two outward tetrahedra glued along one edge (parts of a capture touching): four faces share
    # that edge, which says nothing about which side is out; nothing may be flipped.
    V1, F1 = tetrahedron()
    mirrored = V1[:2].mean(axis=0) * 2 - V1  # through the middle of edge 0-1: its ends swap
    V = np.vstack([V1, mirrored[2:]])
    F2 = np.array([1, 0, 4, 5])[F1[:, ::-1]]  # reversed, as a point reflection turns faces inward
    assert signed_volume(V, F1) > 0 and signed_volume(V, F2) > 0
    F = np.vstack([F1, F2])
    out, n_flipped, orientable = orient_faces(V, F)
    assert n_flipped == 0 and orientable
    np.testing.assert_array_equal(out, F)


def _seamed_frames():
    """Two frames of one template, its vertices in no sorted order, with a seam: the vertices of
    the grid's middle column duplicated for the faces on one side of it (as a UV seam is stored)."""
    V, F = grid(7)
    perm = np.random.default_rng(3).permutation(len(V))
    V, F = V[perm], np.argsort(perm)[F]
    seam = np.flatnonzero(np.isclose(V[:, 0], 0.5))
    copies = {int(v): len(V) + k for k, v in enumerate(seam)}
    right = V[F].mean(axis=1)[:, 0] > 0.5
    F_seamed = F.copy()
    F_seamed[right] = np.vectorize(lambda i: copies.get(int(i), int(i)))(F[right])
    V_seamed = np.vstack([V, V[seam]])
    return V, F, V_seamed, _bend(V_seamed), F_seamed


def _bend(V):
    """The grid bent and turned: another frame, whose sorted vertex order is not the first's."""
    c, s = np.cos(0.5), np.sin(0.5)
    x, y = c * V[:, 0] - s * V[:, 1], s * V[:, 0] + c * V[:, 1]
    return np.stack([x, y, np.sin(2.0 * V[:, 0])], axis=1)


def test_welding_keeps_the_file_vertex_order():
    V, F, V_seamed, _, F_seamed = _seamed_frames()
    V2, F2, rep = clean_mesh(V_seamed, F_seamed, weld=True)
    assert rep.n_welded_vertices == 7
    np.testing.assert_array_equal(V2, V)  # the first occurrences, in the file's order
    assert {tuple(sorted(f)) for f in F2.tolist()} == {tuple(sorted(f)) for f in F.tolist()}


def test_frames_with_duplicated_seam_vertices_still_share_their_triangulation():
    from ltmg_core.shared_mesh import same_triangulation

    _, _, V_seamed, bent, F_seamed = _seamed_frames()
    Va, Fa, _ = clean_mesh(V_seamed, F_seamed, weld=True)
    Vb, Fb, _ = clean_mesh(bent, F_seamed, weld=True)
    assert same_triangulation(Va, Fa, Vb, Fb)
    np.testing.assert_allclose(Vb, _bend(Va))  # the same vertex in both frames


def test_non_manifold_edges_are_counted():
    from ltmg_core.mesh import non_manifold_edges

    V, F = grid(5)
    assert non_manifold_edges(F) == 0
    assert non_manifold_edges(np.vstack([F, [F[5, 0], F[5, 1], len(V)]])) == 1  # a fin on an inner edge


def test_half_edges_follow_each_face_in_its_cyclic_order():
    from ltmg_core.mesh import edges, half_edges

    F = np.array([[0, 1, 2], [2, 1, 3]])
    np.testing.assert_array_equal(half_edges(F), [[0, 1], [2, 1], [1, 2], [1, 3], [2, 0], [3, 2]])
    # the edge 1-2 that both faces share is traversed once each way, and counted once
    np.testing.assert_array_equal(edges(F), [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]])
