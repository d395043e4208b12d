"""The desktop app, driven through its real window (pytest-qt, under Xvfb)."""

from __future__ import annotations

import csv
import os
import time

import numpy as np
import pytest

pytest.importorskip("pytestqt")
if not os.environ.get("DISPLAY"):
    pytest.skip("GUI tests need a display (scripts/test.sh starts Xvfb)", allow_module_level=True)
if os.environ.get("QT_QPA_PLATFORM", "xcb") == "offscreen":
    pytest.skip("pyvistaqt's viewport does not work with QT_QPA_PLATFORM=offscreen", allow_module_level=True)

from conftest import SAMPLE
from qtpy import QtCore, QtGui
from shapes import grid, icosphere, write_obj, xyz_cells

from app.jobs import TransferJob
from app.main import build_window
from ltmg_core import Params, SurfacePoint, read_landmarks, read_mesh

pytestmark = pytest.mark.gui
TARGETS = [str(SAMPLE / n) for n in ("cat1.off", "cat10.off", "cat2.off")]
# The worker prepares the source and three targets: 30-60 s alone here, but a clean-clone run
# timed out at 120 s while two other transfers shared the machine's two cores.
WAIT = 300_000


@pytest.fixture
def window(qtbot, tmp_path, monkeypatch):
    monkeypatch.setenv("LTMG_APP_NO_DIALOGS", "1")
    windows = []

    def make(source=str(SAMPLE / "cat0.off"), targets=(), landmarks=None):
        win = build_window(source, list(targets), landmarks, sample=False,
                           autosave_path=str(tmp_path / "autosave.json"), restore_prompt=False)
        qtbot.addWidget(win)
        win.resize(1500, 950)
        win.show()
        qtbot.waitExposed(win)
        windows.append(win)
        return win

    yield make
    for w in windows:
        w.close()


def idle(win) -> bool:
    return not win._pending_jobs and not win.worker.busy()


def surface_pixel(view, vertex: int) -> QtCore.QPoint:
    """Widget pixel where a vertex facing the camera is drawn."""
    return view.widget_position(view.V[vertex])


def facing_vertex(view) -> int:
    """A vertex near the middle of the screen whose normal faces the camera."""
    cam = view.plotter.renderer.GetActiveCamera()
    d = np.array(cam.GetDirectionOfProjection())
    from ltmg_core.mesh import vertex_normals

    n = vertex_normals(np.asarray(view.V), np.asarray(view.F))
    fp = np.array(cam.GetFocalPoint())
    score = -(n @ d) - 0.02 * np.linalg.norm(view.V - fp, axis=1) / np.ptp(view.V)
    return int(np.argmax(score))


def click(qtbot, view, pos: QtCore.QPoint):
    qtbot.mouseClick(view.plotter.interactor, QtCore.Qt.LeftButton, pos=pos)


def test_a_click_on_the_source_adds_a_surface_landmark_with_undo_and_redo(qtbot, window):
    win = window()
    view = win.source_view
    win.reset_views()
    v = facing_vertex(view)
    click(qtbot, view, surface_pixel(view, v))
    qtbot.waitUntil(lambda: len(win.model.landmarks) == 1, timeout=5000)
    lm = win.model.landmarks[0]
    assert lm.label == "L1"
    # On the surface: barycentric point of a face, and close to the clicked vertex.
    face_pts = view.V[view.F[lm.point.face]]
    np.testing.assert_allclose(lm.point.xyz, lm.point.bary @ face_pts)
    assert np.linalg.norm(lm.point.xyz - view.V[v]) < 0.03 * np.ptp(view.V)
    assert abs(lm.point.bary.sum() - 1) < 1e-9
    win.undo_action.trigger()
    assert win.model.landmarks == []
    win.redo_action.trigger()
    assert [x.label for x in win.model.landmarks] == ["L1"]
    np.testing.assert_allclose(win.model.landmarks[0].point.xyz, lm.point.xyz)


def test_a_camera_drag_does_not_place_a_landmark(qtbot, window):
    win = window()
    view = win.source_view
    w = view.plotter.interactor
    start = surface_pixel(view, facing_vertex(view))
    qtbot.mousePress(w, QtCore.Qt.LeftButton, pos=start)
    for k in range(1, 6):
        qtbot.mouseMove(w, start + QtCore.QPoint(12 * k, 5 * k))
    qtbot.mouseRelease(w, QtCore.Qt.LeftButton, pos=start + QtCore.QPoint(60, 25))
    qtbot.wait(50)
    assert win.model.landmarks == []


def test_transferred_markers_and_export_import_round_trip(qtbot, window, tmp_path):
    win = window(targets=TARGETS[:2], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    for view, t in zip(win._target_views, win.model.targets, strict=True):
        assert len(view.marker_points) == 12 and set(view.marker_labels) == set(win.model.labels())
        for label, p in zip(view.marker_labels, view.marker_points, strict=True):
            np.testing.assert_allclose(p, t.results[label].point.xyz)
    out = tmp_path / "landmarks.csv"
    written = win.export_landmarks(str(out))
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["mesh", "label", "x", "y", "z", "face", "b0", "b1", "b2", "confidence", "part"]
    for t in win.model.targets:
        mine = {r["label"]: r for r in rows if r["mesh"] == t.mesh.path}
        assert len(mine) == 12
        for label, res in t.results.items():
            r = mine[label]
            np.testing.assert_allclose([float(r["x"]), float(r["y"]), float(r["z"])], res.point.xyz)
            assert int(r["face"]) == res.point.face and r["part"] == "0"
    stems = {os.path.basename(p) for p in written}
    for stem in ("cat0", "cat1", "cat10"):
        assert {f"{stem}.fcsv", f"{stem}.mrk.json", f"{stem}.pp"} <= stems
    # Every mesh in one .tps (geometric morphometrics), the source first, landmarks in table order.
    assert {"landmarks.tps", "landmarks.morphologika.txt"} <= stems
    blocks = (tmp_path / "landmarks.tps").read_text().strip().split("LM3=12\n")[1:]
    assert [b.strip().splitlines()[-1] for b in blocks] == ["ID=cat0", "ID=cat1", "ID=cat10"]
    expected = [[lm.point.xyz for lm in win.model.landmarks]]
    expected += [[t.results[lm.label].point.xyz for lm in win.model.landmarks] for t in win.model.targets]
    for block, pts in zip(blocks, expected, strict=True):
        np.testing.assert_allclose(np.loadtxt(block.strip().splitlines()[:-1]), pts)
    # Importing each exported format onto the source gives back the source landmarks.
    before = {lm.label: lm.point.xyz for lm in win.model.landmarks}
    for ext in (".fcsv", ".mrk.json", ".pp", ".csv"):
        path = tmp_path / ("cat0" + ext) if ext != ".csv" else out
        assert win.import_landmarks(str(path)), ext
        after = {lm.label: lm.point.xyz for lm in win.model.landmarks}
        assert set(after) == set(before)
        for k in before:
            np.testing.assert_allclose(after[k], before[k], atol=1e-9)
    assert read_landmarks(tmp_path / "cat1.pp")[0].label in before


def test_a_failing_target_shows_its_error_while_the_others_succeed(qtbot, window, tmp_path):
    sphere = tmp_path / "sphere.obj"
    write_obj(sphere, *icosphere(3))
    win = window(targets=[str(sphere), TARGETS[1]], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and len(win.model.targets[1].results) == 12, timeout=WAIT)
    bad, good = win._target_views
    assert bad.message.isVisible() and "no feature points" in bad.message.text()
    assert len(bad.marker_points) == 0
    assert not good.message.isVisible() and len(good.marker_points) == 12


def test_a_cancelled_job_paints_nothing(qtbot, window):
    win = window(targets=TARGETS[:1], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: any(isinstance(j, TransferJob) for j in win._pending_jobs) or
                    win.model.targets[0].prepared, timeout=WAIT)
    win.cancel()
    qtbot.waitUntil(lambda: not win.worker.busy(), timeout=WAIT)
    qtbot.wait(300)
    assert win.model.targets[0].results == {}
    assert len(win._target_views[0].marker_points) == 0
    assert "cancelled" in win.status_text.text()


def test_gui_stays_responsive_and_a_new_landmark_is_painted_fast(qtbot, window):
    win = window()
    gaps, last = [], [time.perf_counter()]

    def probe():
        now = time.perf_counter()
        gaps.append(now - last[0])
        last[0] = now

    timer = QtCore.QTimer()
    timer.timeout.connect(probe)
    win.add_targets([TARGETS[0], TARGETS[1], TARGETS[2], TARGETS[0]])  # loads and shows them (GUI thread)
    for v in win._target_views:
        qtbot.waitExposed(v)
    # the new views' first paint and shader warm-up are part of adding them, not of preparing them
    qtbot.waitUntil(lambda: all(v.warmed for v in win._target_views), timeout=5000)
    repaint = _slowest_repaint(win._target_views)
    last[0] = time.perf_counter()
    timer.start(10)  # from here on the four are prepared (and matched, refined) in the background
    qtbot.waitUntil(lambda: idle(win) and all(t.ready for t in win.model.targets), timeout=WAIT)
    timer.stop()
    # Under Xvfb one software-rendered repaint of a view takes up to ~0.1 s (the largest gaps
    # measured: 0.07-0.12 s, with or without work in the background), 1.5-3x that on a slow day
    # of this machine, hence bounds in units of the repaint measured just before; engine work
    # on the GUI thread would stall it for seconds. Ordinary turns stay short.
    gaps = np.array(gaps[1:])
    stall = max(0.25, 4 * repaint)
    assert len(gaps) > 50 and gaps.max() < stall, f"event loop stalled {gaps.max():.3f} s (repaint {repaint:.3f} s)"
    assert np.quantile(gaps, 0.95) < 0.05, f"slow event-loop turns: 95% within {np.quantile(gaps, 0.95):.3f} s"
    view = win.source_view
    for vertex in (facing_vertex(view), int(np.argmax(view.V[:, 1]))):
        t0 = time.perf_counter()
        win.model.add_landmark(_point(view, vertex))
        label = win.model.landmarks[-1].label
        qtbot.waitUntil(lambda label=label: all(label in tv.marker_labels for tv in win._target_views),
                        timeout=5000)
        elapsed = time.perf_counter() - t0
        # The engine's part is under 40 ms for the four (benchmarks/bench_stages.py); the rest is
        # four software-rendered repaints under Xvfb: under 0.5 s on the machine this test was
        # written on, 0.55-0.62 s on a slower one of the same kind, 0.85-1.04 s on a slow day
        # (one repaint 0.13-0.14 s). Preparing or refining again, or engine work on the GUI
        # thread, would take seconds.
        bound = max(1.0, 12 * repaint)
        assert elapsed < bound, f"painted on 4 targets in {elapsed:.3f} s (repaint {repaint:.3f} s)"


def _slowest_repaint(views, rounds: int = 3) -> float:
    """The longest synchronous repaint of one of the views (seconds): this display's speed."""
    slowest = 0.0
    for _ in range(rounds):
        for v in views:
            t0 = time.perf_counter()
            v.plotter.ren_win.Render()
            slowest = max(slowest, time.perf_counter() - t0)
    return slowest


def _point(view, v):
    return SurfacePoint.at_vertex(view.V, view.F, v)


def test_screenshot_of_the_sample_shows_four_viewports(qtbot, window, tmp_path):
    win = window(targets=TARGETS, landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    path = tmp_path / "shot.png"
    assert win.save_screenshot(str(path))
    img = QtGui.QImage(str(path))
    assert img.width() > 800 and img.height() > 500
    views = [win.source_view, *win._target_views]
    assert len(views) == 4
    for v in views:
        # every viewport is on the picture and shows the mesh: not a blank white rectangle
        r = v.geometry()
        top_left = v.mapTo(win.centralWidget(), QtCore.QPoint(0, 0))
        crop = img.copy(top_left.x(), top_left.y(), r.width(), r.height())
        grey = np.array([[QtGui.QColor(crop.pixel(x, y)).lightness() for x in range(0, crop.width(), 7)]
                         for y in range(0, crop.height(), 7)])
        assert (grey < 235).mean() > 0.03, "viewport looks blank"
    # three targets share the whole pane (two columns, two rows), none of it left empty
    pane = win.target_scroll.viewport().size()
    assert win._target_columns == 2
    rows = {v.y() for v in win._target_views}
    assert len(rows) == 2
    assert sum(v.height() for v in win._target_views[::2]) > 0.9 * pane.height()


def test_many_targets_keep_a_usable_size_and_scroll(qtbot, window):
    win = window()
    win.add_targets([TARGETS[i % 3] for i in range(10)])
    qtbot.wait(50)
    assert win._target_columns == 3
    assert all(v.height() >= 300 and v.width() >= 200 for v in win._target_views)
    assert win.target_scroll.verticalScrollBar().maximum() > 0
    win.resize(700, 950)  # a narrow window: fewer columns, still no view below the minimum
    qtbot.waitUntil(lambda: win._target_columns < 3, timeout=2000)
    assert all(v.width() >= 200 for v in win._target_views)


@pytest.mark.parametrize(("n", "width", "height", "columns"), [
    (1, 900, 900, 1), (2, 900, 900, 1), (2, 1400, 600, 2), (3, 900, 900, 2), (4, 900, 900, 2),
    (7, 900, 900, 3), (10, 900, 900, 3), (10, 500, 900, 2), (3, 150, 900, 1),
])
def test_target_columns_make_views_largest(n, width, height, columns):
    from app.window import target_columns

    assert target_columns(n, width, height) == columns


@pytest.mark.parametrize("case", ["not_a_mesh", "nan_mesh", "empty_csv", "far_landmarks"])
def test_bad_input_gives_a_message_and_loses_nothing(qtbot, window, tmp_path, case):
    win = window(landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    before = [(lm.label, tuple(lm.point.xyz)) for lm in win.model.landmarks]
    if case == "not_a_mesh":
        p = tmp_path / "x.obj"
        p.write_text("hello\n")
        assert win.add_targets([str(p)]) == 0
        assert "x.obj" in win.last_error
    elif case == "nan_mesh":
        p = tmp_path / "n.obj"
        p.write_text("v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n")
        assert not win.load_source(str(p))
        assert "NaN" in win.last_error
    elif case == "empty_csv":
        p = tmp_path / "e.csv"
        p.write_text("")
        assert not win.import_landmarks(str(p))
        assert "empty" in win.last_error
    else:
        p = tmp_path / "far.csv"
        p.write_text("label,x,y,z\nA,1000,1000,1000\n")
        assert not win.import_landmarks(str(p))
        assert "another mesh" in win.last_error
    assert [(lm.label, tuple(lm.point.xyz)) for lm in win.model.landmarks] == before
    assert win.model.source is not None and win.model.source.name == "cat0.off"


def test_landmarks_on_a_separate_part_of_the_source_are_transferred_on_that_part(qtbot, window, tmp_path):
    """Source and target each with a half-size copy of themselves beside them (another connected
    part, 20% of the area), as in the CLI's test: the parts are shown in their own colour, a click
    on the source's copy places a landmark there, and landmarks imported on the copy land on the
    target's copy on the same faces and barycentric coordinates as the same landmarks on the
    largest part; exported with ``part`` 1 and the part's own face numbers, and kept by a saved
    session. A debris speck (under 1% of the area) is still refused as such."""
    offset = np.array([200.0, 0.0, 0.0])
    V, F, _ = read_mesh(str(SAMPLE / "cat0.off"))
    S, G = icosphere(1)
    speck = 0.5 * S + V.max(axis=0) + 20.0
    write_obj(tmp_path / "src.obj", np.vstack([V, 0.5 * V + offset, speck]),
              np.vstack([F, F + len(V), G + 2 * len(V)]))
    Vt, Ft, _ = read_mesh(TARGETS[1])
    write_obj(tmp_path / "tgt.obj", np.vstack([Vt, 0.5 * Vt - offset]), np.vstack([Ft, Ft + len(Vt)]))
    points = [ln.split(",") for ln in (SAMPLE / "cat0_landmarks.csv").read_text().splitlines()[1:4]]
    body = [f"{p[0]},{p[1]},{p[2]},{p[3]}" for p in points]
    body += [f"{p[0]}_copy,{xyz_cells(0.5 * np.array(p[1:4], dtype=float) + offset)}" for p in points]
    (tmp_path / "lm.csv").write_text("label,x,y,z\n" + "\n".join(body) + "\n")
    # The source's twin, moved (its triangulation, parts included): everything carried exactly.
    write_obj(tmp_path / "twin.obj", np.vstack([V, 0.5 * V + offset]) + 50.0, np.vstack([F, F + len(V)]))
    # The source's largest part with another copy beside it: that part is mapped, not carried.
    write_obj(tmp_path / "half.obj", np.vstack([V, 0.5 * Vt + offset]), np.vstack([F, Ft + len(V)]))
    win = window(source=str(tmp_path / "src.obj"),
                 targets=[str(tmp_path / n) for n in ("tgt.obj", "twin.obj", "half.obj")],
                 landmarks=str(tmp_path / "lm.csv"))
    src, tgt, twin, half = win.model.source, *win.model.targets
    assert [p.rank for p in src.numbering.parts] == [1] and len(src.whole_F) == 2 * len(src.F)
    view = win.source_view
    assert view.others_actor is not None and view.others_actor.GetMapper().GetInput().GetNumberOfCells() == len(F)
    # Markers sized by the largest part, not by the span of the parts set apart.
    assert view.marker_radius == pytest.approx(0.015 * np.linalg.norm(np.ptp(np.asarray(src.V), axis=0)))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 6 for t in (tgt, twin, half)), timeout=WAIT)
    for lm in win.model.landmarks:
        carried = twin.results[lm.label]
        assert carried.confidence == 1.0 and carried.point.face == lm.point.face
        np.testing.assert_allclose(carried.point.xyz, lm.point.xyz + 50.0, atol=1e-9)
    assert all(half.results[p[0]].confidence == 1.0 for p in points)  # carried on the largest part
    mapped = [half.results[f"{p[0]}_copy"] for p in points]
    assert all(r.status == "ok" and r.confidence < 1.0 and r.point.face >= len(half.mesh.F) for r in mapped)
    assert win._target_views[1].title.text().endswith("(source's triangulation: exact)")
    assert win._target_views[2].title.text().endswith("(source's triangulation: exact on its largest part)")
    n_faces = len(tgt.mesh.F)
    for p in points:
        main, copy = tgt.results[p[0]], tgt.results[f"{p[0]}_copy"]
        assert main.status == "ok" and copy.status == "ok"
        assert main.point.face < n_faces and copy.point.face == main.point.face + n_faces
        np.testing.assert_allclose(copy.point.bary, main.point.bary, atol=1e-6)
        np.testing.assert_allclose(copy.point.xyz, 0.5 * main.point.xyz - offset, atol=1e-6 * 200)
        np.testing.assert_allclose(copy.confidence, main.confidence, atol=1e-6)
    # Painted where the answers are.
    tview = win._target_views[0]
    painted = dict(zip(tview.marker_labels, tview.marker_points, strict=True))
    np.testing.assert_allclose(painted[f"{points[0][0]}_copy"], tgt.results[f"{points[0][0]}_copy"].point.xyz)
    # Its minimal graph, drawn on the copies.
    win.model.select(f"{points[0][0]}_copy")
    views = [win.source_view, tview]
    qtbot.waitUntil(lambda: idle(win) and all(v._line_actor is not None for v in views), timeout=WAIT)
    for v, shift in zip(views, (offset, -offset), strict=True):
        drawn = np.asarray(v._line_actor.GetMapper().GetInput().GetPoints().GetData())
        assert np.all(np.linalg.norm(drawn - shift, axis=1) < 0.6 * np.linalg.norm(V, axis=1).max())
    # Exported on the part's own numbering, as ltmg transfer writes it.
    out = tmp_path / "out.csv"
    win.export_landmarks(str(out))
    with open(out, newline="") as fh:
        rows = {(r["mesh"], r["label"]): r for r in csv.DictReader(fh)}
    for mesh in (src, tgt.mesh):
        for p in points:
            main, copy = rows[(mesh.path, p[0])], rows[(mesh.path, f"{p[0]}_copy")]
            assert (main["part"], copy["part"]) == ("0", "1") and copy["face"] == main["face"]
    # A session keeps them on the part.
    win.model.save(str(tmp_path / "s.json"))
    assert win.open_session(str(tmp_path / "s.json"))
    again = {lm.label: lm.point for lm in win.model.landmarks}
    assert again[f"{points[0][0]}_copy"].face >= len(win.model.source.F)
    np.testing.assert_allclose(again[f"{points[0][0]}_copy"].xyz, 0.5 * np.array(points[0][1:4], dtype=float)
                               + offset, atol=1.0)
    # A click on the source's copy places a landmark there; a point on the speck is refused.
    view = win.source_view
    target = 0.5 * V[int(np.argmax(V[:, 1]))] + offset
    view.plotter.camera.focal_point = target
    view.plotter.camera.position = target + np.array([0.0, 400.0, 0.0])
    view.plotter.render()
    n = len(win.model.landmarks)
    view.clicked_at(*view.display_position(target))
    assert len(win.model.landmarks) == n + 1 and win.model.landmarks[-1].point.face >= len(win.model.source.F)
    (tmp_path / "speck.csv").write_text(f"label,x,y,z\nB,{xyz_cells(speck[0])}\n")
    assert not win.import_landmarks(str(tmp_path / "speck.csv"))
    assert "separate part" in win.last_error and "another mesh" not in win.last_error


def test_session_save_and_restore(qtbot, window, tmp_path):
    win = window(targets=TARGETS[:1], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    win.model.rename_landmark("nose_tip", "nose")
    path = tmp_path / "s.json"
    win.model.save(str(path))
    assert os.path.isfile(tmp_path / "autosave.json")
    other = window(source=None)
    assert other.open_session(str(path))
    assert other.model.labels() == win.model.labels()
    assert [t.mesh.path for t in other.model.targets] == [t.mesh.path for t in win.model.targets]
    np.testing.assert_allclose([lm.point.xyz for lm in other.model.landmarks],
                               [lm.point.xyz for lm in win.model.landmarks])


def test_a_click_on_a_ghost_marker_accepts_that_alternative_with_undo(qtbot, window, tmp_path):
    win = window(targets=TARGETS[:1], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and len(win.model.targets[0].results) == 12, timeout=WAIT)
    results = win.model.targets[0].results
    label = next(lab for lab, r in results.items() if r.alternatives)
    before = results[label]
    win.model.select(label)
    view = win._target_views[0]
    qtbot.waitUntil(lambda: len(view.ghost_points) == len(before.alternatives), timeout=5000)
    assert all(key[0] == label for key in view.ghost_keys)
    alt_point = before.alternatives[0][0]
    click(qtbot, view, view.widget_position(view.ghost_points[0]))
    qtbot.waitUntil(lambda: win.model.targets[0].results[label].point == alt_point, timeout=5000)
    after = win.model.targets[0].results[label]
    assert after.confidence == before.alternatives[0][1]
    # painted where it now is, and exported there
    qtbot.waitUntil(lambda: np.allclose(view.marker_points[view.marker_labels.index(label)], alt_point.xyz),
                    timeout=5000)
    win.export_landmarks(str(tmp_path / "all.csv"))
    with open(tmp_path / "all.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if r["label"] == label and "cat1" in r["mesh"]]
    assert len(rows) == 1 and np.allclose([float(rows[0][c]) for c in "xyz"], alt_point.xyz)
    win.model.undo_stack.undo()
    assert win.model.targets[0].results[label].point == before.point
    win.model.undo_stack.redo()
    assert win.model.targets[0].results[label].point == alt_point


def test_a_target_far_in_pose_says_so_in_its_title(qtbot, window):
    win = window(targets=TARGETS[:2], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    assert [v.title.text() for v in win._target_views] == ["cat1.off", "cat10.off"]
    # The sample's maps: cat1 0.087, cat10 0.058; with the far-pose threshold between them:
    win.apply_params(win.model.params.replace(wks_distortion=0.07))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    assert [v.title.text() for v in win._target_views] == ["cat1.off - far pose (9%): review", "cat10.off"]
    win.apply_params(win.model.params.replace(wks_distortion=0.12))  # re-prepared: no stale flag
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    assert [v.title.text() for v in win._target_views] == ["cat1.off", "cat10.off"]


def test_a_target_whose_map_had_a_mirrored_part_turned_back_says_so_in_its_title(qtbot, window):
    win = window(targets=TARGETS[:2], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    assert [v.title.text() for v in win._target_views] == ["cat1.off", "cat10.off"]
    # cat1's map has a patch (10% of the samples) that turns the wrong way; turned back it keeps
    # its turning 0.65 of the time against 0.79 elsewhere: refused, but kept with a margin of 0.2.
    win.apply_params(win.model.params.replace(mirror_margin=0.2))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    assert [v.title.text() for v in win._target_views] == ["cat1.off - part of its map put back: review",
                                                            "cat10.off"]
    assert win.model.targets[0].repaired_share > 0.05
    win.apply_params(win.model.params.replace(mirror_margin=0.1))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    assert [v.title.text() for v in win._target_views] == ["cat1.off", "cat10.off"]



def test_a_target_whose_map_started_without_feature_points_says_so_in_its_title(qtbot, window):
    win = window(targets=TARGETS[1:3], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    assert [v.title.text() for v in win._target_views] == ["cat10.off", "cat2.off"]
    # Matched feature points ignored: both maps start from the wave kernel signature.
    win.apply_params(win.model.params.replace(min_matched_features=1000))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    titles = [v.title.text() for v in win._target_views]
    assert titles[0] == "cat10.off - too few feature points matched: review"
    assert titles[1].startswith("cat2.off") and titles[1].endswith(" - too few feature points matched: review")
    assert all(t.results[lab].point is not None for t in win.model.targets for lab in t.results)
    win.apply_params(win.model.params.replace(min_matched_features=3))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    assert [v.title.text() for v in win._target_views] == ["cat10.off", "cat2.off"]

def test_a_far_target_is_transferred_through_a_milder_one(qtbot, window):
    from ltmg_core import prepare_mesh
    from ltmg_core.family import through
    from ltmg_core.transfer import Landmark, TargetSession, plan_landmark

    win = window(targets=TARGETS[:2], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    # The sample's maps are mild (probe distortion 0.06-0.09): no far-pose route; each target has
    # the other's second opinion, and shows per landmark the surer answer.
    m = win.model
    qtbot.waitUntil(lambda: idle(win) and all(t.opinions for t in m.targets), timeout=WAIT)
    assert [t.route for t in m.targets] == [None, None]
    assert [t.opinions for t in m.targets] == [(m.targets[1].mesh.key,), (m.targets[0].mesh.key,)]
    assert [v.title.text() for v in win._target_views] == ["cat1.off", "cat10.off"]
    params = win._job_params()
    meshes = [prepare_mesh(e.V, e.F, params) for e in (m.source, m.targets[0].mesh, m.targets[1].mesh)]
    lms = [Landmark(lm.label, lm.point) for lm in m.landmarks]
    direct = [[TargetSession(meshes[0], t, params).transfer(plan_landmark(meshes[0], lm, params)) for lm in lms]
              for t in meshes[1:]]
    for k in (0, 1):
        other = through(meshes[2 - k], meshes[1 + k], direct[1 - k], params)
        for d, o in zip(direct[k], other, strict=True):
            shown = m.targets[k].results[d.label]
            assert shown.confidence == pytest.approx(max(d.confidence, o.confidence))
            assert shown.point.face == (d if d.confidence >= o.confidence else o).point.face
    # Any route taken, without second opinions: the target with the worse map goes through the
    # other, all its landmarks.
    win.apply_params(win.model.params.replace(chain_distortion=0.0, chain_gain=10.0, second_opinion=False))
    qtbot.waitUntil(lambda: idle(win) and any(t.route for t in win.model.targets)
                    and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    [far] = [i for i, t in enumerate(m.targets) if t.route]
    near = 1 - far
    assert m.targets[far].route == m.targets[near].mesh.key and m.targets[near].route is None
    assert win._target_views[far].title.text() == f"{m.targets[far].mesh.name} (through {m.targets[near].mesh.name})"
    # The same answers as the engine's route.
    params = win._job_params()
    meshes = [prepare_mesh(e.V, e.F, params) for e in (m.source, m.targets[near].mesh, m.targets[far].mesh)]
    lms = [Landmark(lm.label, lm.point) for lm in m.landmarks]
    first = TargetSession(meshes[0], meshes[1], params)
    first_leg = [first.transfer(plan_landmark(meshes[0], lm, params)) for lm in lms]
    for res in through(meshes[1], meshes[2], first_leg, params):
        shown = m.targets[far].results[res.label]
        assert shown.point.face == res.point.face
        np.testing.assert_allclose(shown.point.bary, res.point.bary, atol=1e-9)
        assert shown.confidence == pytest.approx(res.confidence)


def test_a_frame_with_the_source_triangulation_is_exact_at_once_and_follows_edits(qtbot, window, tmp_path):
    from shapes import bent, write_off

    V, F, _ = read_mesh(SAMPLE / "cat0.off")
    centre, size = V.mean(0), np.ptp(V, axis=0).max()
    frame = tmp_path / "frame.off"
    write_off(frame, bent((V - centre) * (4.0 / size), 0.4) * (size / 4.0) + centre, F)
    win = window(targets=[str(frame), TARGETS[1]], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    t = win.model.targets[0]
    W, Ft = np.asarray(t.mesh.V), np.asarray(t.mesh.F)
    # carried on the GUI thread as soon as both are open: no job for the frame, nothing to wait for
    assert len(t.results) == 12 and not any(win._job_target(j) == 0 for j in win._pending_jobs)
    assert "exact" in win._target_views[0].title.text()
    assert all(win.table.item(r, 4).text() == "exact" for r in range(12))
    for lm in win.model.landmarks:
        res = t.results[lm.label]
        assert res.point.face == lm.point.face and res.confidence == 1.0
        np.testing.assert_allclose(res.point.xyz, lm.point.bary @ W[Ft[lm.point.face]], atol=1e-9)
    qtbot.waitUntil(lambda: idle(win) and len(win.model.targets[1].results) == 12, timeout=WAIT)
    assert all(r.confidence < 1.0 for r in win.model.targets[1].results.values())  # transferred
    assert len(win._target_views[0].marker_points) == 12

    label = win.model.landmarks[0].label
    moved = SurfacePoint.on(V, F, 100, [0.2, 0.3, 0.5])
    win.model.move_landmark(label, moved)
    np.testing.assert_allclose(t.results[label].point.xyz, moved.bary @ W[Ft[100]], atol=1e-9)
    win.undo_action.trigger()
    first = win.model.landmarks[0].point
    np.testing.assert_allclose(t.results[label].point.xyz, first.bary @ W[Ft[first.face]], atol=1e-9)

    # Turned off in the parameters, the frame is transferred like any other target.
    win.apply_params(win.model.params.replace(shared_triangulation=False))
    assert "exact" not in win._target_views[0].title.text()
    qtbot.waitUntil(lambda: idle(win) and len(win.model.targets[0].results) == 12, timeout=WAIT)
    assert all(r.confidence < 1.0 for r in win.model.targets[0].results.values())

    # Back on: exact again at once; then another source, whose triangulation the frame does not
    # have: the frame is prepared and transferred.
    win.apply_params(win.model.params.replace(shared_triangulation=True))
    assert all(r.confidence == 1.0 for r in win.model.targets[0].results.values()) and len(t.results) == 12
    assert win.load_source(TARGETS[1])
    view = win.source_view
    win.model.add_landmark(SurfacePoint.at_vertex(view.V, view.F, facing_vertex(view)))
    assert "exact" not in win._target_views[0].title.text()
    qtbot.waitUntil(lambda: idle(win) and len(win.model.targets[0].results) == 1, timeout=WAIT)
    assert all(r.confidence < 1.0 and r.point is not None for r in win.model.targets[0].results.values())


def test_a_landmark_dragged_on_a_target_is_placed_there_by_hand_undoable_and_saved(qtbot, window, tmp_path):
    win = window(targets=TARGETS[:1], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and len(win.model.targets[0].results) == 12, timeout=WAIT)
    view = win._target_views[0]
    win.reset_views()
    dest = facing_vertex(view)
    # the landmark drawn farthest (on screen) from the destination, so the drop is a real move
    end = surface_pixel(view, dest)
    pix = [view.widget_position(p) for p in view.marker_points]
    k = int(np.argmax([abs(p.x() - end.x()) + abs(p.y() - end.y()) for p in pix]))
    label, start = view.marker_labels[k], pix[k]
    before = win.model.targets[0].results[label]
    w = view.plotter.interactor
    qtbot.mousePress(w, QtCore.Qt.LeftButton, pos=start)
    for s in np.linspace(0.1, 1.0, 8):
        qtbot.mouseMove(w, start + (end - start) * float(s))
    ratio = w.devicePixelRatioF()
    expected = view.pick_surface(end.x() * ratio, (w.height() - end.y()) * ratio)  # drawn under the drop
    qtbot.mouseRelease(w, QtCore.Qt.LeftButton, pos=end)
    after = win.model.targets[0].results[label]
    assert win.model.selected == label and after.diagnostics.get("chosen") == "by hand"
    assert win.table.item(win.model.index_of(label), 4).text() == "by hand"
    assert after.confidence == 1.0 and not after.alternatives
    assert np.linalg.norm(after.point.xyz - expected.xyz) < 0.01 * np.ptp(view.V)
    assert np.linalg.norm(after.point.xyz - before.point.xyz) > 0.1 * np.ptp(view.V)
    np.testing.assert_allclose(after.point.xyz, after.point.bary @ view.V[view.F[after.point.face]], atol=1e-9)
    qtbot.waitUntil(lambda: np.allclose(view.marker_points[view.marker_labels.index(label)], after.point.xyz),
                    timeout=5000)
    # a press and release in place moves nothing
    n_undo = win.model.undo_stack.count()
    here = view.widget_position(after.point.xyz)
    qtbot.mousePress(w, QtCore.Qt.LeftButton, pos=here)
    qtbot.mouseRelease(w, QtCore.Qt.LeftButton, pos=here)
    assert win.model.undo_stack.count() == n_undo and win.model.targets[0].results[label] == after

    # saved with the session and put back when it is opened
    path = tmp_path / "s.json"
    win.model.save(str(path))
    other = window(source=None)
    assert other.open_session(str(path))
    restored = other.model.targets[0].results[label]
    assert restored.point.face == after.point.face and restored.confidence == 1.0
    qtbot.waitUntil(lambda: idle(other) and len(other.model.targets[0].results) == 12, timeout=WAIT)
    assert other.model.targets[0].results[label].point.face == after.point.face  # wins over the engine's

    win.model.undo_stack.undo()
    assert win.model.targets[0].results[label] == before
    win.model.undo_stack.redo()
    assert win.model.targets[0].results[label] == after


def test_a_source_landmark_dragged_slides_on_the_surface_in_one_undo_step(qtbot, window):
    win = window(landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    view, w = win.source_view, win.source_view.plotter.interactor
    win.reset_views()
    qtbot.wait(100)
    end = surface_pixel(view, facing_vertex(view))
    pix = [view.widget_position(p) for p in view.marker_points]
    k = int(np.argmax([abs(p.x() - end.x()) + abs(p.y() - end.y()) for p in pix]))
    label, start = view.marker_labels[k], pix[k]
    before, n_undo = win.model.landmark(label).point, win.model.undo_stack.count()
    qtbot.mousePress(w, QtCore.Qt.LeftButton, pos=start)  # in place: selects, moves nothing
    qtbot.mouseRelease(w, QtCore.Qt.LeftButton, pos=start)
    assert win.model.selected == label and win.model.undo_stack.count() == n_undo
    qtbot.mousePress(w, QtCore.Qt.LeftButton, pos=start)
    for s in np.linspace(0.1, 1.0, 8):
        qtbot.mouseMove(w, start + (end - start) * float(s))
    ratio = w.devicePixelRatioF()
    expected = view.pick_surface(end.x() * ratio, (w.height() - end.y()) * ratio)
    qtbot.mouseRelease(w, QtCore.Qt.LeftButton, pos=end)
    moved = win.model.landmark(label).point
    assert win.model.undo_stack.count() == n_undo + 1
    assert np.linalg.norm(moved.xyz - expected.xyz) < 0.01 * np.ptp(view.V)
    assert np.linalg.norm(moved.xyz - before.xyz) > 0.1 * np.ptp(view.V)
    win.undo_action.trigger()
    assert win.model.landmark(label).point == before
    # let go off the surface: nothing moves, and the marker is drawn where it was
    qtbot.waitUntil(lambda: np.allclose(view.marker_points[view.marker_labels.index(label)], before.xyz),
                    timeout=5000)
    n_undo = win.model.undo_stack.count()
    qtbot.mousePress(w, QtCore.Qt.LeftButton, pos=start)
    corner = QtCore.QPoint(3, 3)
    for s in np.linspace(0.1, 1.0, 8):
        qtbot.mouseMove(w, start + (end - start) * float(s))  # over the surface (drawn there)...
    assert not np.allclose(view.marker_points[view.marker_labels.index(label)], before.xyz)
    qtbot.mouseMove(w, corner)  # ... then off it
    qtbot.mouseRelease(w, QtCore.Qt.LeftButton, pos=corner)
    assert win.model.undo_stack.count() == n_undo and win.model.landmark(label).point == before
    np.testing.assert_allclose(view.marker_points[view.marker_labels.index(label)], before.xyz)


def test_a_ghost_drawn_over_a_landmark_marker_still_takes_the_click(qtbot, window):
    win = window(targets=TARGETS[:1])
    view = win._target_views[0]
    win.reset_views()
    qtbot.wait(100)
    p = view.V[facing_vertex(view)]
    near = p + 0.004 * np.ptp(view.V, axis=0)  # a few pixels away on screen
    view.set_markers(p[None], np.ones((1, 3)), ["L1"])
    view.set_ghosts(near[None], np.ones((1, 3)), [("L1", 0)])
    a, b = view.widget_position(p), view.widget_position(near)
    assert 0 < abs(a.x() - b.x()) + abs(a.y() - b.y()) < 10  # both under the cursor
    with qtbot.waitSignal(view.ghost_clicked, timeout=2000) as blocker:
        click(qtbot, view, b)
    assert blocker.args == ["L1", 0]


def test_the_parameters_dialog_gives_back_every_parameter_with_its_type(qtbot):
    from app.params_dialog import ParamsDialog

    params = Params().replace(descriptor_start_k=(10, 40), orientation_weights=(0.5,), bump_widths=(0.1, 0.3))
    dialog = ParamsDialog(params)
    qtbot.addWidget(dialog)
    back = dialog.params()
    assert back == params
    assert all(isinstance(k, int) for k in back.descriptor_start_k)  # sizes stay integers
    assert "basis size" in dialog._editors["descriptor_start_k"].toolTip()  # "a, b : ..." documents both
    assert "basis size" in dialog._editors["orientation_weights"].toolTip()
    dialog._editors["descriptor_start_k"].setText("20; 30")
    assert dialog.params().descriptor_start_k == (20, 30)


def test_review_walks_the_least_confident_answers_and_turns_the_views_to_them(qtbot, window):
    win = window(targets=TARGETS[:2], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in win.model.targets), timeout=WAIT)
    answers = sorted((r.confidence, i, lab) for i, t in enumerate(win.model.targets) for lab, r in t.results.items())
    queue = win.model.review_queue()
    assert len(queue) == 3  # a tenth of 24 answers, rounded up
    assert [c for _, _, c in queue] == [c for c, _, _ in answers[:3]]
    assert all(win.model.targets[i].results[lab].confidence == c for i, lab, c in queue)

    assert win.review_next_action.shortcut().toString() == "N"
    assert win.review_previous_action.shortcut().toString() == "Shift+N"
    win.review_next_action.trigger()  # Review > Next least confident
    i, label, _ = queue[0]
    assert win.model.selected == label
    assert "Review 1 of 3" in win.status_text.text() and label in win.status_text.text()
    # each view looks at its own position of the landmark, from outside, with nothing in between:
    # the surface drawn at the middle of the view is that point
    spots = [(win.source_view, win.model.landmark(label).point)]
    spots += [(v, t.results[label].point) for v, t in zip(win._target_views, win.model.targets, strict=True)]
    for view, point in spots:
        cam = view.plotter.renderer.GetActiveCamera()
        np.testing.assert_allclose(cam.GetFocalPoint(), point.xyz, atol=1e-6 * np.ptp(view.V))
        c = view.V[view.F[point.face]]
        normal = np.cross(c[1] - c[0], c[2] - c[0])
        assert np.dot(cam.GetDirectionOfProjection(), normal) < 0
        radius = 0.5 * np.linalg.norm(np.ptp(view.V, axis=0))  # closer than the whole mesh's framing (3.9 radii)
        assert radius < np.linalg.norm(np.array(cam.GetPosition()) - point.xyz) < 2.5 * radius
        drawn = view.pick_surface(*view.display_position(point.xyz))
        assert drawn is not None and np.linalg.norm(drawn.xyz - point.xyz) < 0.01 * radius

    assert win.review_step(1) == queue[1]
    win.review_previous_action.trigger()
    assert win.model.selected == queue[0][1]
    assert win.review_step(-1) == queue[2]  # wraps around
    # an answer placed by hand is reviewed: it leaves the queue, which takes no other in its place
    win.model.place_on_target(i, label, win.model.targets[i].results[label].point)
    assert win.model.review_queue() == queue[1:]
    # Y keeps the answer under review (queue[2]) as it is, undoably, and goes on to the next
    j, other, _ = queue[2]
    kept = win.model.targets[j].results[other]
    assert win.review_confirm_action.shortcut().toString() == "Y"
    win.review_confirm_action.trigger()
    checked = win.model.targets[j].results[other]
    assert checked.point == kept.point and checked.confidence == 1.0
    assert win.table.item(win.model.index_of(other), 4 + j).text() == "checked"
    assert win.model.review_queue() == queue[1:2] and win.model.selected == queue[1][1]
    assert "Review 1 of 1 left" in win.status_text.text()
    saved = [c for c in win.model.to_json()["choices"] if c["label"] == other]  # kept with the session
    assert saved[0]["kind"] == "checked" and saved[0]["engine_confidence"] == kept.confidence
    win.model.undo_stack.undo()
    assert win.model.targets[j].results[other] == kept and win.model.review_queue() == queue[1:]


def test_the_users_zoom_stays_while_landmarks_are_selected_added_and_painted(qtbot, window):
    # pyvista refits the camera when an actor is added to a renderer whose camera it did not set
    # itself (every user rotation and zoom): selecting a landmark used to lose the user's zoom
    win = window(targets=TARGETS[:1], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    qtbot.waitUntil(lambda: idle(win) and len(win.model.targets[0].results) == 12, timeout=WAIT)
    views = win._all_views()
    for v in views:
        cam = v.plotter.renderer.GetActiveCamera()
        cam.Dolly(3.0)  # as the mouse wheel does
        cam.Azimuth(30.0)
        v.plotter.render()

    def cameras():
        return [np.r_[v.plotter.renderer.GetActiveCamera().GetPosition(),
                      v.plotter.renderer.GetActiveCamera().GetFocalPoint()] for v in views]

    before = cameras()
    win.model.select("chin")  # its graph drawn as paths on both meshes
    qtbot.waitUntil(lambda: idle(win) and all(v._line_actor is not None for v in views), timeout=WAIT)
    win._toggle_features(True)
    qtbot.waitUntil(lambda: all(v._feature_actor is not None for v in views), timeout=WAIT)
    win.model.add_landmark(SurfacePoint.at_vertex(views[0].V, views[0].F, 100))  # markers drawn again
    qtbot.waitUntil(lambda: idle(win) and len(win.model.targets[0].results) == 13, timeout=WAIT)
    for b, a in zip(before, cameras(), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9 * np.abs(b).max())


def test_a_view_turned_to_a_point_sees_it_past_what_stands_in_front(qtbot):
    from app.views import MeshView

    floor_V, floor_F = grid(21, 2.0)
    roof_V, roof_F = grid(5, 0.4)
    roof_V = roof_V + np.array([0.8, 0.8, 0.3])  # a square hovering over the floor's centre
    V, F = np.vstack([floor_V, roof_V]), np.vstack([floor_F, roof_F + len(floor_V)])
    view = MeshView("t")
    qtbot.addWidget(view)
    view.resize(400, 400)
    view.show()
    qtbot.waitExposed(view)
    view.set_mesh(V, F)
    radius = 0.5 * np.linalg.norm(np.ptp(floor_V, axis=0))

    def looks_at(point) -> np.ndarray:
        view.look_at(point)
        cam = view.plotter.renderer.GetActiveCamera()
        np.testing.assert_allclose(cam.GetFocalPoint(), point.xyz, atol=1e-9)
        drawn = view.pick_surface(*view.display_position(point.xyz))
        assert drawn is not None and np.linalg.norm(drawn.xyz - point.xyz) < 0.01 * radius
        return np.array(cam.GetDirectionOfProjection())

    # in the open: straight down the normal (+z)
    np.testing.assert_allclose(looks_at(SurfacePoint.at_vertex(V, F, 2 * 21 + 2)), [0, 0, -1], atol=1e-9)
    # under the roof: from above still, tilted past its edge (30 degrees would hit it, 55 do not)
    tilted = looks_at(SurfacePoint.at_vertex(V, F, 10 * 21 + 10))
    assert np.degrees(np.arccos(-tilted[2])) == pytest.approx(55.0, abs=1e-6)
    # boxed in (a lid all over): nearer than the lid, looking up at the point's side of it
    lid_V, lid_F = grid(3, 6.0)
    V2 = np.vstack([floor_V, lid_V + np.array([-2.0, -2.0, 0.3])])  # wider than any tilt gets past
    F2 = np.vstack([floor_F, lid_F[:, ::-1] + len(floor_V)])  # facing down, at the floor
    view.set_mesh(V2, F2)
    looks_at(SurfacePoint.at_vertex(V2, F2, 10 * 21 + 10))
    assert 0 < view.plotter.renderer.GetActiveCamera().GetPosition()[2] < 0.3  # between the floor and the lid


def test_linked_tall_views_show_their_whole_meshes(qtbot, window):
    """Linked views copy the source's framing relative to what fits each view's own shape: in a
    tall target view every vertex of its mesh is drawn inside it (the source's distance, copied
    from its wide view, cut a sitting cat's ear and paws off there)."""
    win = window(targets=[TARGETS[2], TARGETS[0]])  # cat2 sits: wider than tall
    qtbot.waitUntil(lambda: all(v.V is not None for v in win._target_views), timeout=WAIT)
    qtbot.wait(300)  # the views' resizes are handled one event-loop turn later
    assert win.linked_cameras
    for view in win._target_views:
        w, h = view.plotter.interactor.width(), view.plotter.interactor.height()
        assert w < h  # the case this is about
        drawn = np.array([(p.x(), p.y()) for p in map(view.widget_position, view.V[::10])])
        assert drawn[:, 0].min() >= 0 and drawn[:, 0].max() <= w, view.title.text()
        assert drawn[:, 1].min() >= 0 and drawn[:, 1].max() <= h, view.title.text()
        assert max(np.ptp(drawn[:, 0]) / w, np.ptp(drawn[:, 1]) / h) > 0.4  # and not lost in the middle


def test_a_target_removed_takes_its_view_and_answers_and_the_other_loses_its_second_opinion(qtbot, window, tmp_path):
    import json

    from ltmg_core import prepare_mesh
    from ltmg_core.transfer import Landmark, TargetSession, plan_landmark

    win = window(targets=TARGETS[:2], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    m = win.model
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 and t.opinions for t in m.targets), timeout=WAIT)
    removed, kept = m.targets[0].mesh.key, m.targets[1].mesh.key
    assert m.targets[1].opinions == (removed,)  # cat10's second opinion goes through cat1
    view = win._target_views[0]
    qtbot.mouseClick(view.close_button, QtCore.Qt.LeftButton)
    assert [t.mesh.key for t in m.targets] == [kept] and len(win._target_views) == 1
    assert win.target_grid.getItemPosition(win.target_grid.indexOf(win._target_views[0]))[:2] == (0, 0)
    assert [win.table.horizontalHeaderItem(c).text() for c in range(win.table.columnCount())][4:] == ["cat10.off"]
    qtbot.waitUntil(lambda: idle(win) and len(m.targets[0].results) == 12, timeout=WAIT)
    # Its answers are now the direct map's alone (no second opinion through the removed target).
    assert m.targets[0].opinions == () and m.targets[0].route is None
    params = win._job_params()
    source, target = (prepare_mesh(e.V, e.F, params) for e in (m.source, m.targets[0].mesh))
    session = TargetSession(source, target, params)
    for lm in m.landmarks:
        direct = session.transfer(plan_landmark(source, Landmark(lm.label, lm.point), params))
        shown = m.targets[0].results[lm.label]
        assert shown.point.face == direct.point.face
        assert shown.confidence == pytest.approx(direct.confidence)
    assert sorted(win._target_views[0].marker_labels) == sorted(m.labels())
    with open(win.autosave_path, encoding="utf-8") as fh:
        saved = json.dumps(json.load(fh))
    assert "cat1.off" not in saved and "cat10.off" in saved


def test_a_landmark_marked_missing_on_a_target_is_exported_as_missing_undoable_and_saved(qtbot, window, tmp_path):
    win = window(targets=TARGETS[:2], landmarks=str(SAMPLE / "cat0_landmarks.csv"))
    m = win.model
    qtbot.waitUntil(lambda: idle(win) and all(len(t.results) == 12 for t in m.targets), timeout=WAIT)
    label = m.landmarks[3].label
    engine = m.targets[0].results[label]
    # The table's context menu on that landmark's cell of the first target offers it.
    [(text, do)] = win.table.cell_actions(3, 4)
    assert text == f"Mark {label} missing on cat1.off"
    assert win.table.cell_actions(3, 1) == []  # not on the source's coordinates
    do()
    res = m.targets[0].results[label]
    assert res.point is None and res.diagnostics["chosen"] == "missing"
    assert win.table.item(3, 4).text() == "missing"
    assert [text for text, _ in win.table.cell_actions(3, 4)] == [f"Use the engine's answer for {label} on cat1.off"]
    qtbot.waitUntil(lambda: label not in win._target_views[0].marker_labels, timeout=10_000)
    assert label in win._target_views[1].marker_labels and not win._target_views[0].message.isVisible()
    # Exported as missing: no CSV row on that target, NA in the .tps (the source first).
    out = tmp_path / "out.csv"
    win.export_landmarks(str(out))
    with open(out, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    on_cat1 = [r["label"] for r in rows if r["mesh"].endswith("cat1.off")]
    assert label not in on_cat1 and len(on_cat1) == 11
    source, cat1, cat10 = (tmp_path / "out.tps").read_text().strip().split("LM3=12\n")[1:]
    assert cat1.splitlines()[3] == "NA NA NA" and "NA" not in source + cat10
    # Saved with the session, and put back from it; undone, the engine's answer is back.
    saved = [c for c in m.to_json()["choices"] if c["label"] == label]
    assert saved == [{"target": m.targets[0].mesh.path, "label": label, "kind": "missing",
                      "engine_confidence": engine.confidence}]
    m.undo_stack.undo()
    assert m.targets[0].results[label] == engine and win.table.item(3, 4).text() != "missing"
    assert m.restore_choices(saved) == 1 and m.targets[0].results[label].point is None
    m.undo_stack.redo()  # (the restore is not an undo step; redo marks it again, the same)
    # In review, M marks the answer under review missing and goes on to the next; the queue
    # counts it with the engine's confidence, so it does not take another in its place.
    queue = m.review_queue()
    win.review_step(1)
    i, first, _ = queue[0]
    assert win.review_missing_action.shortcut().toString() == "M"
    win.review_missing_action.trigger()
    assert m.targets[i].results[first].point is None and m.review_queue() == queue[1:]
    assert m.selected == queue[1][1]
    # From the table, back to the engine's answer (asked for again: the same as before).
    [(text, back)] = win.table.cell_actions(3, 4)  # (still missing there)
    assert text == f"Use the engine's answer for {label} on cat1.off"
    back()
    qtbot.waitUntil(lambda: idle(win) and label in m.targets[0].results, timeout=WAIT)
    again = m.targets[0].results[label]
    assert again.point.face == engine.point.face and again.confidence == pytest.approx(engine.confidence)
    assert label not in m.targets[0].accepted and win.table.cell_actions(3, 4)[0][0].startswith("Mark")
