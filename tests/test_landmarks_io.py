"""Landmark files: CSV, Slicer .fcsv and .mrk.json, MeshLab .pp, .tps; round trips, errors and fuzzing."""

import json
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ltmg_core import LandmarkFileError, NamedPoint, read_landmarks, write_landmarks
from ltmg_core.landmarks_io import format_landmarks, parse_landmarks

POINTS = [
    NamedPoint("nose tip", (0.1, -78.62364959716797, 73.0)),
    NamedPoint("ear, left", (12.02178955078125, -63.6, 92.1)),
    NamedPoint('quote"d', (-1e-3, 2.5e5, -0.0)),
]


@pytest.mark.parametrize("ext", [".csv", ".fcsv", ".mrk.json", ".pp"])
def test_round_trip_is_exact(tmp_path, ext):
    path = tmp_path / ("lm" + ext)
    write_landmarks(path, POINTS, mesh_name="cat0.off")
    back = read_landmarks(path)
    assert [p.label for p in back] == [p.label for p in POINTS]
    np.testing.assert_array_equal([p.xyz for p in back], [p.xyz for p in POINTS])
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp")]


def test_slicer_ras_files_are_converted_to_lps(tmp_path):
    fcsv = tmp_path / "ras.fcsv"
    fcsv.write_text("# Markups fiducial file version = 4.10\n# CoordinateSystem = 0\n"
                    "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n"
                    "vtkMRMLMarkupsFiducialNode_0,1,2,3,0,0,0,1,1,1,0,A,,\n")
    assert read_landmarks(fcsv)[0] == NamedPoint("A", (-1.0, -2.0, 3.0))
    mrk = tmp_path / "ras.mrk.json"
    mrk.write_text(json.dumps({"markups": [{"type": "Fiducial", "coordinateSystem": "RAS",
                                            "controlPoints": [{"label": "B", "position": [1, 2, 3]}]}]}))
    assert read_landmarks(mrk)[0] == NamedPoint("B", (-1.0, -2.0, 3.0))


def test_csv_extra_columns_and_mesh_filter(tmp_path):
    path = tmp_path / "export.csv"
    path.write_text("mesh,label,x,y,z,face,confidence\n"
                    "a.off,L1,1,2,3,7,0.9\nb.off,L1,4,5,6,8,0.8\nb.off,L2,7,8,9,9,0.7\n")
    assert [p.xyz for p in read_landmarks(path)] == [(1.0, 2.0, 3.0)]
    assert [p.label for p in read_landmarks(path, mesh="/data/b.off")] == ["L1", "L2"]


def test_failed_rows_without_coordinates_are_skipped(tmp_path):
    path = tmp_path / "out.csv"
    path.write_text("target,label,x,y,z,status\nt.off,A,1,2,3,ok\nt.off,B,,,,no feature points\n")
    assert [p.label for p in read_landmarks(path)] == ["A"]


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("e.csv", "", "empty"),
        ("h.csv", "a,b,c\n1,2,3\n", "lacks the column"),
        ("n.csv", "label,x,y,z\nA,1,two,3\n", "line 2: 'two' is not a number"),
        ("d.csv", "label,x,y,z\nA,1,2,3\nA,4,5,6\n", "appears twice"),
        ("i.csv", "label,x,y,z\nA,1,inf,3\n", "not finite"),
        ("o.csv", "label,x,y,z\n", "no landmarks"),
        ("j.mrk.json", "{not json", "not valid JSON"),
        ("k.mrk.json", '{"markups": []}', "no 'markups'"),
        ("x.pp", "<PickedPoints><point x='1' y='2'/></PickedPoints>", "lacks x, y or z"),
        ("y.pp", "<html/>", "not a MeshLab PickedPoints"),
        ("b.pp", "\xff\xfe garbage", "not valid XML|not a text"),
        ("z.txt", "label,x,y,z\n", "unknown landmark format"),
        ("a.tps", "LM=2\n1 2\n3 4\nID=a\n", "two-dimensional"),
        ("c.tps", "LM3=3\n1 2 3\n4 5 6\n", "ends after 2 points"),
        ("f.tps", "LM3=1\n1 2\n", "expected three coordinates"),
        ("g.tps", "ID=x\n", "no LM3= block"),
        ("h.tps", "LM3=1e300\n1 2 3\n", "ends after 1 points"),
        ("m.tps", "LM3=-2\n1 2 3\n", "LM3=-2"),
    ],
)
def test_malformed_files_raise_the_documented_error(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(LandmarkFileError, match=message):
        read_landmarks(path)


def test_missing_file(tmp_path):
    with pytest.raises(LandmarkFileError, match="cannot be read"):
        read_landmarks(tmp_path / "none.csv")


def _mutations(fmt):
    base = format_landmarks(POINTS, fmt, "m.obj")
    return st.one_of(
        st.binary(max_size=400),
        st.text(max_size=400).map(lambda t: t.encode("utf-8", "surrogatepass")),
        st.tuples(st.integers(0, len(base)), st.integers(0, len(base)), st.text(max_size=20)).map(
            lambda t: (base[: min(t[0], t[1])] + t[2] + base[max(t[0], t[1]):]).encode("utf-8", "surrogatepass")
        ),
    )


@pytest.mark.parametrize("fmt", ["csv", "fcsv", "mrk.json", "pp", "tps"])
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_files_raise_only_the_documented_error(fmt, data):
    blob = data.draw(_mutations(fmt))
    try:
        points = parse_landmarks(blob, fmt, "fuzz")
    except LandmarkFileError:
        return
    assert points and all(isinstance(p, NamedPoint) and p.label for p in points)
    assert all(np.isfinite(p.xyz).all() for p in points)


def test_specimen_files_hold_every_mesh_in_landmark_order_with_missing_ones_na():
    from ltmg_core.landmarks_io import format_specimens

    specimens = [("src", [(0.0, 1.0, 2.0), (3.0, 4.0, 5.5)]), ("t1", [None, (-1.0, 0.0, 1e-3)])]
    assert format_specimens(specimens, "tps") == (
        "LM3=2\n0.0 1.0 2.0\n3.0 4.0 5.5\nID=src\nLM3=2\nNA NA NA\n-1.0 0.0 0.001\nID=t1\n")
    assert format_specimens(specimens, "morphologika") == (
        "[individuals]\n2\n[landmarks]\n2\n[dimensions]\n3\n[names]\nsrc\nt1\n[rawpoints]\n"
        "'#src\n0.0 1.0 2.0\n3.0 4.0 5.5\n'#t1\nNA NA NA\n-1.0 0.0 0.001\n")
    with pytest.raises(ValueError):
        format_specimens([("a", [(0.0, 0.0, 0.0)]), ("b", [])], "tps")


def test_tps_specimens_are_read_by_mesh_name_in_order_with_missing_ones_skipped(tmp_path):
    path = tmp_path / "lab.tps"
    path.write_text("LM3=3\n1 2 3\n4 5 6\n7 8 9\nID=cat0\n"
                    "LM3=3\n1 1 1\nNA NA NA\n2 2 2\nIMAGE=cat1.jpg\nSCALE=0.5\n")
    assert read_landmarks(path) == read_landmarks(path, mesh="/data/cat0.off") == [
        NamedPoint("L1", (1.0, 2.0, 3.0)), NamedPoint("L2", (4.0, 5.0, 6.0)), NamedPoint("L3", (7.0, 8.0, 9.0))]
    # cat1: named by its image, coordinates times its scale, the missing L2 left out
    assert read_landmarks(path, mesh="cat1.obj") == [NamedPoint("L1", (0.5, 0.5, 0.5)),
                                                     NamedPoint("L3", (1.0, 1.0, 1.0))]
    one = tmp_path / "one.tps"
    write_landmarks(one, POINTS, mesh_name="cat0.off")
    assert one.read_text().splitlines()[-1] == "ID=cat0"
    np.testing.assert_array_equal([p.xyz for p in read_landmarks(one)], [p.xyz for p in POINTS])
