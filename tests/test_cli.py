"""The ``ltmg`` command line contract: columns, exit codes, messages."""

import csv
import subprocess
import sys

import numpy as np
import pytest
from conftest import SAMPLE
from shapes import icosphere, write_obj, xyz_cells

from ltmg_core.cli import main
from ltmg_core.landmarks_io import TRANSFER_COLUMNS

SRC, LMS = str(SAMPLE / "cat0.off"), str(SAMPLE / "cat0_landmarks.csv")


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


@pytest.fixture(scope="module")
def sphere_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("m") / "sphere.obj"
    write_obj(p, *icosphere(3))
    return str(p)


def test_transfer_writes_every_row_with_the_contract_columns(tmp_path, capsys):
    out = tmp_path / "out.csv"
    tgt = str(SAMPLE / "cat10.off")
    assert main(["transfer", SRC, LMS, tgt, "-o", str(out), "--quiet"]) == 0
    rows = read_rows(out)
    assert tuple(rows[0]) == TRANSFER_COLUMNS
    body = rows[1:]
    assert len(body) == 12 and all(r[0] == tgt and r[-2] == "ok" and r[-3] == "0" and r[-1] == "0" for r in body)
    for r in body:
        x, y, z = map(float, r[2:5])
        b = np.array(list(map(float, r[6:9])))
        assert int(r[5]) >= 0 and abs(b.sum() - 1) < 1e-9 and np.all(b >= 0)
        assert 0.0 <= float(r[9]) <= 1.0 and np.isfinite([x, y, z]).all()
    assert capsys.readouterr().err == ""  # --quiet


def test_a_failing_target_gives_exit_3_and_keeps_the_others(tmp_path, sphere_path):
    out = tmp_path / "out.csv"
    good = str(SAMPLE / "cat10.off")
    tps = tmp_path / "all.tps"
    code = main(["transfer", SRC, LMS, sphere_path, good, str(tmp_path / "missing.off"), "-o", str(out), "--quiet",
                 "--tps", str(tps), "--morphologika", str(tmp_path / "all.txt")])
    assert code == 3
    rows = read_rows(out)[1:]
    by_target = {}
    for r in rows:
        by_target.setdefault(r[0], []).append(r)
    assert all(r[-2] == "ok" for r in by_target[good]) and len(by_target[good]) == 12
    assert all("no feature points" in r[-2] and r[2] == "" for r in by_target[sphere_path])
    assert all("no such file" in r[-2] for r in by_target[str(tmp_path / "missing.off")])
    # The morphometrics file: the source, then each target in order; failed ones all NA.
    blocks = [b.strip().splitlines() for b in tps.read_text().split("LM3=12\n")[1:]]
    assert [b[-1] for b in blocks] == ["ID=cat0", "ID=sphere", "ID=cat10", "ID=missing"]
    assert all(line == "NA NA NA" for b in (blocks[1], blocks[3]) for line in b[:-1])
    np.testing.assert_allclose(np.loadtxt(blocks[2][:-1]), [[float(c) for c in r[2:5]] for r in by_target[good]])
    assert (tmp_path / "all.txt").read_text().startswith("[individuals]\n4\n[landmarks]\n12\n")


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "ltmg_core.cli", *args], capture_output=True, text=True)


@pytest.mark.parametrize(
    ("make", "expect"),
    [
        (lambda d: ["transfer", str(d / "nope.off"), LMS, SRC, "-o", str(d / "o.csv")], "nope.off: no such file"),
        (lambda d: ["transfer", SRC, str(d / "bad.csv"), SRC, "-o", str(d / "o.csv")], "bad.csv"),
        (lambda d: ["transfer", SRC, str(d / "far.csv"), SRC, "-o", str(d / "o.csv")], "another mesh"),
        (lambda d: ["transfer", SRC, LMS, SRC, "-o", str(d / "no" / "dir" / "o.csv")], "does not exist"),
    ],
)
def test_unusable_input_exits_2_with_one_line_and_no_traceback(tmp_path, make, expect):
    (tmp_path / "bad.csv").write_text("label,x,y\nA,1,2\n")
    (tmp_path / "far.csv").write_text("label,x,y,z\nA,1000,1000,1000\n")
    proc = run_cli(*make(tmp_path))
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and expect in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "o.csv").exists()


def test_a_landmark_on_a_speck_of_the_source_is_refused_as_such(tmp_path):
    """A landmark on a connected part smaller than 1% of the mesh's area (scan debris) is named
    as lying there, not as belonging to another mesh, and the component warning is printed once,
    with the file's name."""
    from ltmg_core import read_mesh

    V, F, _ = read_mesh(SRC)
    S, G = icosphere(2)
    ball = 3.0 * S + V.max(axis=0) + 20.0  # 0.6% of the area
    write_obj(tmp_path / "two.obj", np.vstack([V, ball]), np.vstack([F, G + len(V)]))
    (tmp_path / "lm.csv").write_text(f"label,x,y,z\nA,{xyz_cells(V[0])}\nB,{xyz_cells(ball[0])}\n")
    proc = run_cli("transfer", str(tmp_path / "two.obj"), str(tmp_path / "lm.csv"), SRC, "-o", str(tmp_path / "o.csv"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 2 and "two.obj: the mesh has 2 connected components" in lines[0]
    assert "landmark 'B' lies on a separate part of the mesh smaller than 1% of its area" in lines[1]
    assert "another mesh" not in lines[1]
    assert not (tmp_path / "o.csv").exists()


def test_landmarks_on_another_part_are_transferred_on_that_part_to_the_targets_part(tmp_path):
    """Source and target each with a half-size copy of themselves beside them (another connected
    part, 20% of the area): the landmarks on the copy are transferred on it alone, so to the same
    faces and barycentric coordinates as the same landmarks on the largest part (the engine does
    not depend on position or scale), rows in the landmark file's order with ``part`` 1. A target
    without such a part fails those landmarks only; a target with the copy's triangulation gets
    them carried (given twice, it has its rows twice, target by target)."""
    offset = np.array([200.0, 0.0, 0.0])
    src = with_copy(tmp_path, SRC, "src.obj", offset)
    tgt = with_copy(tmp_path, str(SAMPLE / "cat10.off"), "tgt.obj", -offset)
    twin = with_copy(tmp_path, SRC, "twin.obj", 2 * offset)  # the copy's triangulation, moved
    lines = (SAMPLE / "cat0_landmarks.csv").read_text().splitlines()
    points = [ln.split(",") for ln in lines[1:5]]
    body = [f"{p[0]},{p[1]},{p[2]},{p[3]}" for p in points]
    body += [f"{p[0]}_copy,{xyz_cells(0.5 * np.array(p[1:4], dtype=float) + offset)}" for p in points]
    (tmp_path / "lm.csv").write_text("label,x,y,z\n" + "\n".join(body) + "\n")
    out = tmp_path / "o.csv"
    plain = str(SAMPLE / "cat1.off")
    code = main(["transfer", src, str(tmp_path / "lm.csv"), tgt, plain, twin, twin, "-o", str(out), "--quiet",
                 "--no-second-opinion"])
    assert code == 3
    rows = [dict(zip(TRANSFER_COLUMNS, r, strict=True)) for r in read_rows(out)[1:]]
    labels = [p[0] for p in points] + [f"{p[0]}_copy" for p in points]
    assert [r["label"] for r in rows] == labels * 4  # target by target, in the file's order
    assert [r["target"] for r in rows[::8]] == [tgt, plain, twin, twin]
    on_tgt = {r["label"]: r for r in rows if r["target"] == tgt}
    for p in points:
        main_row, copy_row = on_tgt[p[0]], on_tgt[f"{p[0]}_copy"]
        assert main_row["part"] == "0" and copy_row["part"] == "1" and copy_row["status"] == "ok"
        assert copy_row["face"] == main_row["face"]
        np.testing.assert_allclose([float(copy_row[b]) for b in ("b0", "b1", "b2")],
                                   [float(main_row[b]) for b in ("b0", "b1", "b2")], atol=1e-9)
        xyz = np.array([float(main_row[c]) for c in "xyz"])
        np.testing.assert_allclose([float(copy_row[c]) for c in "xyz"], 0.5 * xyz - offset, atol=1e-6)
        assert abs(float(copy_row["confidence"]) - float(main_row["confidence"])) < 1e-9
    on_plain = [r for r in rows if r["target"] == plain]
    assert all(r["status"] == "ok" for r in on_plain[:4])
    assert all(r["status"].startswith("no part of this mesh corresponds") and r["x"] == "" for r in on_plain[4:])
    on_twin = {r["label"]: r for r in rows if r["target"] == twin}
    for p in points:  # carried: on the twin's copy where its largest part has the landmark, at confidence 1
        xyz = np.array([float(on_twin[p[0]][c]) for c in "xyz"])
        np.testing.assert_allclose([float(on_twin[f"{p[0]}_copy"][c]) for c in "xyz"], 0.5 * xyz + 2 * offset,
                                   atol=1e-6)
        assert float(on_twin[f"{p[0]}_copy"]["confidence"]) == 1.0


def test_landmarks_all_on_another_part_say_what_became_of_each_target(tmp_path, capsys):
    """No landmark on the largest part: the targets are still read, their problems said (a
    missing file), and the part's landmarks transferred to the others, in the target's part
    numbering."""
    offset = np.array([200.0, 0.0, 0.0])
    src = with_copy(tmp_path, SRC, "src.obj", offset)
    tgt = with_copy(tmp_path, str(SAMPLE / "cat10.off"), "tgt.obj", -offset)
    points = [ln.split(",") for ln in (SAMPLE / "cat0_landmarks.csv").read_text().splitlines()[1:4]]
    (tmp_path / "lm.csv").write_text("label,x,y,z\n" + "".join(
        f"{p[0]},{xyz_cells(0.5 * np.array(p[1:4], dtype=float) + offset)}\n" for p in points))
    missing = str(tmp_path / "missing.obj")
    assert main(["transfer", src, str(tmp_path / "lm.csv"), tgt, missing, "-o", str(tmp_path / "o.csv")]) == 3
    err = capsys.readouterr().err
    assert "missing.obj" in err and "no such file" in err.lower()
    assert "3 landmark(s) on the source's part 1 (20% of the mesh's area)" in err
    assert "to the corresponding part of 1 of 2 target(s)" in err
    rows = [dict(zip(TRANSFER_COLUMNS, r, strict=True)) for r in read_rows(tmp_path / "o.csv")[1:]]
    assert [(r["target"], r["status"], r["part"]) for r in rows[:3]] == [(tgt, "ok", "1")] * 3
    assert all(r["target"] == missing and "no such file" in r["status"].lower() for r in rows[3:])


def with_copy(folder, path, name, offset):
    """The mesh with a half-size copy of itself moved by ``offset``, as another connected part."""
    from ltmg_core import read_mesh

    V, F, _ = read_mesh(path)
    write_obj(folder / name, np.vstack([V, 0.5 * V + offset]), np.vstack([F, F + len(V)]))
    return str(folder / name)


def test_progress_goes_to_stderr_unless_quiet(tmp_path):
    proc = run_cli("transfer", SRC, LMS, str(SAMPLE / "cat2.off"), "-o", str(tmp_path / "o.csv"))
    assert proc.returncode == 0 and proc.stdout == ""
    assert "12/12 landmarks transferred" in proc.stderr
    # and which answers to look at first: the least confident tenth of the 12, rounded up
    with open(tmp_path / "o.csv", newline="") as fh:
        conf = sorted(float(r["confidence"]) for r in csv.DictReader(fh) if r["rank"] == "0")
    assert f"review first the least confident tenth: 2 answer(s) with confidence <= {conf[1]:.2f}" in proc.stderr


def test_a_command_runs_on_one_blas_thread_as_the_workers_do(tmp_path, monkeypatch):
    """The --jobs workers run one BLAS thread; so does the command itself (its rows would
    otherwise depend on --jobs where rounding decides between near-equal maps), and the
    process's own limit is back afterwards."""
    from threadpoolctl import threadpool_info, threadpool_limits

    import ltmg_core.cli as cli

    def blas_threads():
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    seen = []
    monkeypatch.setattr(cli, "cmd_transfer", lambda args: seen.append(blas_threads()) or 0)
    with threadpool_limits(limits=2, user_api="blas"):  # as a process on two cores starts
        assert blas_threads() == {2}
        assert main(["transfer", SRC, LMS, SRC, "-o", str(tmp_path / "out.csv"), "--quiet"]) == 0
        assert seen == [{1}]
        assert blas_threads() == {2}


def test_transfer_runs_in_parallel_by_default_only_where_it_pays():
    from ltmg_core.cli import auto_jobs

    assert [auto_jobs(n, cores=2) for n in (1, 4, 7, 8, 9)] == [1, 1, 1, 2, 2]
    assert [auto_jobs(n, cores=2, large=True) for n in (1, 3, 4, 9)] == [1, 1, 2, 2]
    assert auto_jobs(8, cores=4) == 4 and auto_jobs(30, cores=32) == 8
    assert auto_jobs(8, cores=16) == 8 and auto_jobs(4, cores=16, large=True) == 4
    assert auto_jobs(12, cores=1) == 1 and auto_jobs(12, cores=1, large=True) == 1


def test_a_tps_landmark_file_gives_the_same_answers_as_the_csv_under_numbered_labels(tmp_path):
    from ltmg_core.landmarks_io import format_specimens, read_landmarks

    named = read_landmarks(LMS)
    tps = tmp_path / "lab.tps"
    tps.write_text(format_specimens([("other", [(0.0, 0.0, 0.0)] * len(named)),
                                     ("cat0", [p.xyz for p in named])], "tps"))
    tgt = str(SAMPLE / "cat10.off")
    assert main(["transfer", SRC, LMS, tgt, "-o", str(tmp_path / "a.csv"), "--quiet"]) == 0
    assert main(["transfer", SRC, str(tps), tgt, "-o", str(tmp_path / "b.csv"), "--quiet"]) == 0
    a, b = read_rows(tmp_path / "a.csv")[1:], read_rows(tmp_path / "b.csv")[1:]
    assert [r[1] for r in b] == [f"L{k}" for k in range(1, len(named) + 1)]  # the cat0 specimen, in order
    assert [r[2:] for r in a] == [r[2:] for r in b]
