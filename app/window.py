"""The main window: source viewport and landmark table on the left, target viewports on the right."""

from __future__ import annotations

import logging
import os
import uuid
from dataclasses import replace

import numpy as np
from qtpy import QtCore, QtGui, QtWidgets

from ltmg_core import LandmarkFileError, MeshError, Progress, read_landmarks, read_mesh
from ltmg_core.inputs import snap_landmarks
from ltmg_core.landmarks_io import (
    EXPORT_COLUMNS,
    LANDMARK_EXTENSIONS,
    NamedPoint,
    atomic_write_text,
    format_rows,
    format_specimens,
    write_landmarks,
)
from ltmg_core.mesh import MESH_EXTENSIONS
from ltmg_core.params import Params
from ltmg_core.parts import PartNumbering, other_parts
from ltmg_core.shared_mesh import same_triangulation
from ltmg_core.surface import SurfacePoint
from ltmg_core.transfer import Landmark, shared_triangulation_result

from .jobs import (
    ForgetJob,
    MeshData,
    PartTransferJob,
    Paths,
    PathsJob,
    PreparedInfo,
    PrepareJob,
    RouteInfo,
    RouteJob,
    TransferBatch,
    TransferJob,
    frozen,
)
from .model import MISSING, MeshEntry, SessionModel, read_session
from .params_dialog import ParamsDialog
from .table import LandmarkTable
from .views import MeshView, ProgressBar, SourceView, bounding_sphere, label_color
from .worker import EngineWorker

log = logging.getLogger(__name__)

MESH_FILTER = "Meshes (*.obj *.off *.ply *.stl)"
LANDMARK_FILTER = "Landmarks (*.csv *.fcsv *.mrk.json *.json *.pp *.tps)"
MAX_TARGET_COLUMNS = 3
GHOST_ALTERNATIVES = 2  # alternatives per landmark drawn as ghost markers
TARGET_HEIGHT = 300  # smallest target view: three rows of three visible at once in a 1000-pixel window
TARGET_WIDTH = 200


def target_columns(n: int, width: int, height: int, min_width: int = TARGET_WIDTH,
                   min_height: int = TARGET_HEIGHT, max_columns: int = MAX_TARGET_COLUMNS) -> int:
    """Columns of the target grid for ``n`` views in a ``width`` x ``height`` pane.

    Among the column counts whose rows all fit the pane at ``min_height`` or more, the one that
    makes each view largest (the smaller of its width and height: meshes are viewed whole); when
    none fits, the pane scrolls and the most columns at least ``min_width`` wide show the most
    views.
    """
    n = max(n, 1)
    widest = max(1, min(max_columns, n, width // min_width))
    fitting = []
    for c in range(1, widest + 1):
        rows = -(-n // c)
        if height / rows >= min_height:
            fitting.append((min(width / c, height / rows), -c))
    return -max(fitting)[1] if fitting else widest


def default_autosave_path() -> str:
    base = QtCore.QStandardPaths.writableLocation(QtCore.QStandardPaths.AppDataLocation) or os.path.expanduser(
        "~/.ltmg")
    return os.path.join(base, "autosave.json")


class MainWindow(QtWidgets.QMainWindow):
    """``ltmg-app``: place landmarks on the source, see them transferred on every target."""

    def __init__(self, autosave_path: str | None = None, restore_prompt: bool = True, parent=None):
        super().__init__(parent)
        self.setWindowTitle("ltmg — landmark transfer")
        self.resize(1600, 1000)
        self.setAcceptDrops(True)
        self.model = SessionModel(self)
        self.worker = EngineWorker(self)
        self.worker.event.connect(self._on_worker_event)
        self.worker.failed.connect(self._on_worker_failed)
        self.worker.finished_job.connect(self._on_job_finished)
        self.worker.restarted.connect(self._on_worker_restarted)
        self.worker.start()
        self.autosave_path = autosave_path if autosave_path is not None else default_autosave_path()
        self.show_labels = True
        self.show_features = False
        self.show_full_graph = False
        self.show_all_alternatives = False  # otherwise only the selected landmark's are drawn
        self.linked_cameras = True
        self._sync_pending = False
        self._review_at: tuple[int, str] | None = None  # (target index, label) last brought into view for review
        self._target_views: list[MeshView] = []
        self._target_columns = 0
        self._pending_jobs: set = set()
        self._routed = None  # (source key, target keys, params) of the last RouteJob
        self._paint_queue: dict = {}
        self._paint_timer = QtCore.QTimer(self)
        self._paint_timer.timeout.connect(self._paint_next)
        # Progress is shown at most ~6 times a second: each change of a widget re-composites the
        # whole window with its OpenGL views, which is slow in software rendering.
        self._progress_pending: dict = {}  # target index -> fraction, and "status" -> (message, fraction)
        self._progress_timer = QtCore.QTimer(self)
        self._progress_timer.setSingleShot(True)
        self._progress_timer.setInterval(150)
        self._progress_timer.timeout.connect(self._show_progress)
        self._build_ui()
        self._build_menus()
        self._connect_model()
        if restore_prompt:
            QtCore.QTimer.singleShot(0, self._offer_restore)

    # -- construction ------------------------------------------------------------------------

    def _build_ui(self) -> None:
        self.source_view = SourceView(self)
        self.source_view.surface_clicked.connect(self._on_surface_clicked)
        self.source_view.marker_pressed.connect(self.model.select)
        self.source_view.marker_dropped.connect(self._on_marker_dropped)
        self.table = LandmarkTable(self.model, self)
        left = QtWidgets.QSplitter(QtCore.Qt.Vertical)
        left.addWidget(self.source_view)
        left.addWidget(self.table)
        left.setStretchFactor(0, 3)
        left.setStretchFactor(1, 1)
        self.target_grid = QtWidgets.QGridLayout()
        self.target_grid.setSpacing(4)
        grid_host = QtWidgets.QWidget()
        grid_host.setLayout(self.target_grid)
        self.target_scroll = QtWidgets.QScrollArea()
        self.target_scroll.setWidgetResizable(True)
        self.target_scroll.setWidget(grid_host)
        self.target_scroll.viewport().installEventFilter(self)
        self.empty_hint = QtWidgets.QLabel("Add target meshes (File > Add targets, or drop files here)")
        self.empty_hint.setAlignment(QtCore.Qt.AlignCenter)
        self.target_grid.addWidget(self.empty_hint, 0, 0)
        splitter = QtWidgets.QSplitter(QtCore.Qt.Horizontal)
        splitter.addWidget(left)
        splitter.addWidget(self.target_scroll)
        splitter.setStretchFactor(0, 2)
        splitter.setStretchFactor(1, 3)
        splitter.setSizes([640, 960])
        self.setCentralWidget(splitter)
        self.status_text = QtWidgets.QLabel("")
        self.status_progress = ProgressBar(12)
        self.status_progress.setFixedWidth(220)
        self.status_progress.hide()
        self.cancel_button = QtWidgets.QPushButton("Cancel")
        self.cancel_button.clicked.connect(self.cancel)
        self.cancel_button.hide()
        sb = self.statusBar()
        sb.addWidget(self.status_text, 1)
        sb.addPermanentWidget(self.status_progress)
        sb.addPermanentWidget(self.cancel_button)

    def _action(self, menu, text, slot, shortcut=None, checkable=False, checked=False):
        act = QtGui.QAction(text, self)
        if shortcut:
            act.setShortcut(QtGui.QKeySequence(shortcut))
        act.setCheckable(checkable)
        if checkable:
            act.setChecked(checked)
            act.toggled.connect(slot)
        else:
            act.triggered.connect(slot)
        menu.addAction(act)
        return act

    def _build_menus(self) -> None:
        mb = self.menuBar()
        f = mb.addMenu("&File")
        self._action(f, "Open source...", self._ask_source, "Ctrl+O")
        self._action(f, "Add targets...", self._ask_targets, "Ctrl+T")
        f.addSeparator()
        self._action(f, "Import landmarks...", self._ask_import, "Ctrl+I")
        self._action(f, "Export landmarks...", self._ask_export, "Ctrl+E")
        f.addSeparator()
        self._action(f, "Open session...", self._ask_open_session)
        self._action(f, "Save session...", self._ask_save_session, "Ctrl+S")
        self._action(f, "Save screenshot...", self._ask_screenshot)
        f.addSeparator()
        self._action(f, "Quit", self.close, "Ctrl+Q")
        e = mb.addMenu("&Edit")
        undo = self.model.undo_stack.createUndoAction(self, "Undo")
        undo.setShortcut(QtGui.QKeySequence("Ctrl+Z"))
        redo = self.model.undo_stack.createRedoAction(self, "Redo")
        redo.setShortcuts([QtGui.QKeySequence("Ctrl+Shift+Z"), QtGui.QKeySequence("Ctrl+Y")])
        e.addAction(undo)
        e.addAction(redo)
        self.undo_action, self.redo_action = undo, redo
        e.addSeparator()
        self._action(e, "Delete landmark", self.delete_selected, "Del")
        self._action(e, "Rename landmark", self._rename_selected, "F2")
        v = mb.addMenu("&View")
        self._action(v, "Landmark labels", self._toggle_labels, checkable=True, checked=True)
        self._action(v, "Feature points", self._toggle_features, checkable=True)
        self._action(v, "Full graph", self._toggle_full_graph, checkable=True)
        self._action(v, "Alternatives of every landmark", self._toggle_all_alternatives, checkable=True)
        self._action(v, "Link cameras", self._toggle_link, checkable=True, checked=True)
        self._action(v, "Reset view", self.reset_views, "R")
        r = mb.addMenu("&Review")
        self.review_next_action = self._action(r, "Next least confident", lambda: self.review_step(1), "N")
        self.review_previous_action = self._action(r, "Previous least confident", lambda: self.review_step(-1),
                                                   "Shift+N")
        self.review_confirm_action = self._action(r, "Keep this one (checked)", self.confirm_reviewed, "Y")
        self.review_missing_action = self._action(r, "Missing on this target", self.mark_reviewed_missing, "M")
        t = mb.addMenu("&Transfer")
        self._action(t, "Run now", self.run_transfers, "F5")
        self._action(t, "Cancel", self.cancel, "Esc")
        self._action(t, "Parameters...", self._ask_params)

    def _connect_model(self) -> None:
        m = self.model
        m.landmarks_changed.connect(self._repaint_all_markers)
        m.selection_changed.connect(self._on_selection)
        m.target_changed.connect(self._repaint_target)
        m.landmarks_edited.connect(self._transfer_labels)
        m.answers_dropped.connect(lambda _index: self.run_transfers())
        m.undo_stack.indexChanged.connect(self.autosave)

    # -- loading -----------------------------------------------------------------------------------

    def _read(self, path: str) -> MeshEntry | None:
        try:
            V, F, rep = read_mesh(path)
        except MeshError as exc:
            self.report_error(str(exc))
            return None
        for w in rep.warnings:
            self.status_text.setText(f"{os.path.basename(path)}: {w}")
        numbering = PartNumbering(len(V), len(F), tuple(other_parts((V, F), rep.dropped_parts)))
        return MeshEntry(uuid.uuid4().hex, os.path.abspath(path), frozen(V), frozen(F), rep.warnings,
                         rep.dropped_parts, numbering)

    def load_source(self, path: str) -> bool:
        mesh = self._read(path)
        if mesh is None:
            return False
        self.worker.cancel_all()
        if self.model.source is not None:
            self._submit(ForgetJob((self.model.source.key,)))
        self.model.set_source(mesh)
        self.source_view.set_mesh(mesh.whole_V, mesh.whole_F, len(mesh.F))
        self.source_view.set_title(f"source: {mesh.name}")
        self._submit(PrepareJob(MeshData(mesh.key, mesh.name, mesh.V, mesh.F), self._job_params(), None))
        for i in range(len(self.model.targets)):
            self._set_target_title(i)
        self._link_cameras()
        self.autosave()
        return True

    def add_targets(self, paths) -> int:
        added = 0
        for path in paths:
            mesh = self._read(path)
            if mesh is None:
                continue
            i = self.model.add_target(mesh)
            view = MeshView(mesh.name, self, min_size=(TARGET_WIDTH, TARGET_HEIGHT), closable=True)
            view.set_mesh(mesh.whole_V, mesh.whole_F, len(mesh.F))
            view.close_requested.connect(lambda key=mesh.key: self.remove_target(key))
            view.ghost_clicked.connect(lambda label, k, key=mesh.key: self._accept_alternative(key, label, k))
            view.marker_clicked.connect(self.model.select)
            view.marker_pressed.connect(self.model.select)
            view.marker_dropped.connect(lambda label, point, key=mesh.key: self._place_by_hand(key, label, point))
            self._target_views.append(view)
            self._set_target_title(i)
            if self._shares_triangulation(i):
                self._carry_shared(i)
            else:
                self._submit(PrepareJob(MeshData(mesh.key, mesh.name, mesh.V, mesh.F), self._job_params(), i))
                view.set_progress(0.0)
            added += 1
        self.empty_hint.setVisible(not self._target_views)
        self._layout_targets()
        self._link_cameras()
        if added and self.isVisible():
            # Show the new views now and compile their shaders while the user waits for the
            # files to open, rather than later while results are painted.
            QtWidgets.QApplication.processEvents()
            for view in self._target_views[-added:]:
                view.warm_up()
        self.autosave()
        return added

    def _layout_targets(self) -> None:
        """Lay the target views out in as many columns as make them largest in the pane; rows
        share its height, down to ``TARGET_HEIGHT`` each, beyond which the pane scrolls."""
        views = self._target_views
        area = self.target_scroll.viewport().size()
        columns = target_columns(len(views), area.width(), area.height())
        if columns == self._target_columns and all(self.target_grid.indexOf(v) >= 0 for v in views):
            return
        self._target_columns = columns
        for view in views:
            self.target_grid.removeWidget(view)
        for r in range(self.target_grid.rowCount()):
            self.target_grid.setRowStretch(r, 0)
        for c in range(self.target_grid.columnCount()):
            self.target_grid.setColumnStretch(c, 0)
        for i, view in enumerate(views):
            self.target_grid.addWidget(view, i // columns, i % columns)
        for r in range(-(-len(views) // columns)):
            self.target_grid.setRowStretch(r, 1)
        for c in range(columns):
            self.target_grid.setColumnStretch(c, 1)

    def set_landmarks_from(self, points: list[NamedPoint], name: str) -> bool:
        src = self.model.source
        if src is None:
            self.report_error("open a source mesh first")
            return False
        try:
            landmarks = snap_landmarks(np.asarray(src.V), np.asarray(src.F), points, name, dropped=src.dropped,
                                       parts=src.numbering.parts)
        except LandmarkFileError as exc:
            self.report_error(str(exc))
            return False
        self.model.replace_landmarks([(lm.label, src.numbering.from_part(lm.part, lm.point)) for lm in landmarks])
        return True

    def import_landmarks(self, path: str) -> bool:
        try:
            points = read_landmarks(path, mesh=self.model.source.path if self.model.source else None)
        except LandmarkFileError as exc:
            self.report_error(str(exc))
            return False
        return self.set_landmarks_from(points, os.path.basename(path))

    def open_session(self, path: str) -> bool:
        try:
            data = read_session(path)
        except ValueError as exc:
            self.report_error(str(exc))
            return False
        self.clear_targets()
        if data.get("params"):
            self.model.params = Params.from_dict(data["params"])
        if not data.get("source") or not self.load_source(data["source"]):
            return False
        points = []
        src = self.model.source
        for entry in data.get("landmarks", []):
            try:
                face = int(entry["face"])
                bary = np.asarray(entry["bary"], dtype=float)
                if not (0 <= face < len(src.whole_F)) or bary.shape != (3,) or not np.all(np.isfinite(bary)):
                    raise ValueError
                points.append((str(entry["label"]), SurfacePoint.on(src.whole_V, src.whole_F, face, bary)))
            except (KeyError, ValueError, TypeError):
                self.report_error(f"{os.path.basename(path)}: a landmark does not fit the source mesh; skipped")
        if points:
            self.model.replace_landmarks(points, "Open session")
        self.add_targets(data.get("targets", []))
        self.model.restore_choices(data.get("choices", []))
        return True

    def remove_target(self, key: str) -> bool:
        """Take target ``key`` out of the session (its view's close button): its view, answers and
        the worker's state of it go. A target whose far route or second opinion went through it
        is transferred again without it, and the family's routes are decided again.

        The worker's jobs are all cancelled (it cancels by submission order, not by target) and
        what they were doing for the other targets is asked for again."""
        m = self.model
        i = m.target_index(key)
        if i < 0:
            return False
        name = m.targets[i].mesh.name
        self.worker.cancel_all()
        self._pending_jobs.clear()
        self._submit(ForgetJob((key,)))
        self._close_view(self._target_views.pop(i))
        m.remove_target(i)
        for t in m.targets:
            if t.route == key or key in t.opinions:
                t.route, t.opinions = None, ()
                t.versions.clear()  # its answers came through the removed target
        # Queued paints and progress name targets by their index, which has changed.
        self._paint_queue = {k: paint for k, paint in self._paint_queue.items() if k[0] != "markers"}
        self._progress_pending.clear()
        self._review_at = None
        self._routed = None
        for v in self._target_views:
            v.set_progress(None)
        self._target_columns = 0  # lay the rest out again, without the gap
        self._layout_targets()
        self.empty_hint.setVisible(not self._target_views)
        self._link_cameras()
        self.run_transfers()
        self._repaint_all_markers()
        self._request_graph_paths()
        self.status_text.setText(f"removed {name}")
        self.autosave()
        return True

    def _close_view(self, view: MeshView) -> None:
        """A target view out of the grid, its VTK window closed, the widget deleted."""
        self.target_grid.removeWidget(view)
        view.plotter.close()
        view.deleteLater()

    def clear_targets(self) -> None:
        self.worker.cancel_all()
        if self.model.targets:
            self._submit(ForgetJob(tuple(t.mesh.key for t in self.model.targets)))
        for view in self._target_views:
            self._close_view(view)
        self._target_views.clear()
        while self.model.targets:
            self.model.remove_target(len(self.model.targets) - 1)
        self.empty_hint.setVisible(True)

    # -- jobs --------------------------------------------------------------------------------------

    def _submit(self, job) -> None:
        self._pending_jobs.add(job)
        self.worker.submit(job)
        self._update_busy()

    def _job_params(self) -> Params:
        """The model's parameters, plus the alternatives the app shows as ghost markers."""
        p = self.model.params
        if p.method == "refined" and p.alternatives < GHOST_ALTERNATIVES:
            p = replace(p, alternatives=GHOST_ALTERNATIVES)
        return p

    def _landmark_tuples(self, labels=None):
        out = []
        for lm in self.model.landmarks:
            if labels is None or lm.label in labels:
                out.append((lm.label, lm.version, lm.point))
        return tuple(out)

    def _transfer_labels(self, labels) -> None:
        """Re-transfer only the landmarks that changed, on every prepared target."""
        m = self.model
        if m.source is None:
            return
        items = self._landmark_tuples(set(labels))
        if not items:
            return
        for i, t in enumerate(m.targets):
            if self._shares_triangulation(i):
                self._carry_shared(i, set(labels))
            elif t.prepared and m.source_prepared:
                self._submit_transfers(i, items)

    def _submit_transfers(self, i: int, items, main: bool = True) -> None:
        """Transfer some landmarks (``_landmark_tuples``) to target ``i``: those on the source's
        largest part by the engine's map (with ``main``, even none: the target is then matched
        and refined), those on its other parts part by part (:class:`PartTransferJob`)."""
        m, t = self.model, self.model.targets[i]
        asked = {(label, version) for j in self._pending_jobs if isinstance(j, PartTransferJob)
                 and j.target_key == t.mesh.key and not j.cancelled.is_set() for label, version, _ in j.landmarks}
        on_parts = tuple(x for x in items if x[2].face >= len(m.source.F) and (x[0], x[1]) not in asked)
        if main:
            on_main = tuple(x for x in items if x[2].face < len(m.source.F))
            self._submit(TransferJob(m.source.key, t.mesh.key, i, self._job_params(), on_main))
        if on_parts:
            self._submit(PartTransferJob(m.source.key, m.source.numbering, t.mesh.key, t.mesh.name,
                                         t.mesh.numbering, i, self._job_params(), on_parts))

    def _shares_triangulation(self, i: int) -> bool:
        """Target ``i`` has the source's triangulation (frames of one animation, meshes registered
        to one template): its landmarks are carried on their faces and barycentric coordinates
        here, without the worker (:mod:`ltmg_core.shared_mesh`)."""
        m = self.model
        if m.source is None or not m.params.shared_triangulation:
            return False
        t = m.targets[i]
        return same_triangulation(m.source.V, m.source.F, t.mesh.V, t.mesh.F)

    def _carry_shared(self, i: int, labels=None) -> None:
        """The landmarks on the source's largest part carried to target ``i``'s (the same
        triangulation); those on its other parts are transferred part by part (their parts may
        differ)."""
        m, t = self.model, self.model.targets[i]
        current = [lm for lm in m.landmarks if labels is None or lm.label in labels]
        on_main = [lm for lm in current if lm.point.face < len(m.source.F)]
        result = shared_triangulation_result([Landmark(lm.label, lm.point) for lm in on_main], t.mesh.V, t.mesh.F)
        t.route, t.opinions = None, ()  # (not marked prepared: with another source it is prepared by the worker)
        m.set_target_results(i, [(lm.version, res) for lm, res in zip(on_main, result.landmarks, strict=True)], None)
        self._submit_transfers(i, tuple((lm.label, lm.version, lm.point) for lm in current), main=False)

    def _set_target_title(self, i: int, via_name: str | None = None) -> None:
        t = self.model.targets[i]
        name, shared = t.mesh.name, self._shares_triangulation(i)
        if shared:
            # (answers on other parts are carried only where those parts share it too)
            mapped = any(r.point is not None and "shared_triangulation" not in r.diagnostics
                         and "chosen" not in r.diagnostics for r in t.results.values())
            name += " (source's triangulation: exact on its largest part)" if mapped else \
                " (source's triangulation: exact)"
        elif via_name is not None:
            name += f" (through {via_name})"
        if not shared and t.map_distortion > self.model.params.wks_distortion:
            # as ltmg transfer's note: the map changes probe distances more than ordinary poses'
            name += f" - far pose ({100 * t.map_distortion:.0f}%): review"
        if not shared and t.repaired_share > 0:  # as ltmg transfer's note
            name += " - part of its map put back: review"
        if not shared and t.descriptor_start:  # as ltmg transfer's note
            name += " - too few feature points matched: review"
        self._target_views[i].set_title(name)

    def run_transfers(self) -> None:
        """Prepare what is not prepared and transfer every stale landmark."""
        m = self.model
        if m.source is None:
            return
        if not m.source_prepared:
            src = MeshData(m.source.key, m.source.name, m.source.V, m.source.F)
            self._submit(PrepareJob(src, self._job_params(), None))
        for i, t in enumerate(m.targets):
            self._set_target_title(i, None if t.route is None else self._mesh_name(t.route))
            if self._shares_triangulation(i):
                stale = m.stale_labels(i)
                if stale:
                    self._carry_shared(i, set(stale))
            elif not t.prepared:
                self._submit(PrepareJob(MeshData(t.mesh.key, t.mesh.name, t.mesh.V, t.mesh.F), self._job_params(), i))
            elif m.source_prepared:
                stale = m.stale_labels(i)
                if stale or not t.ready:  # an empty transfer still matches and refines the target
                    self._submit_transfers(i, self._landmark_tuples(set(stale)))
        self._route_family()

    def _route_family(self) -> None:
        """Once the source and every target are prepared, ask the worker how each target is best
        reached (a pose far from the source's may go through a milder target); again whenever the
        family or the parameters change."""
        m = self.model
        members = [t for i, t in enumerate(m.targets) if not self._shares_triangulation(i)]
        if m.source is None or not m.source_prepared or len(members) < 2 or not all(t.prepared for t in members):
            return
        family = tuple(t.mesh.key for t in members)
        signature = (m.source.key, family, self._job_params())
        if signature != self._routed:
            self._routed = signature
            self._submit(RouteJob(m.source.key, family, self._job_params()))

    def _apply_routes(self, info: RouteInfo) -> None:
        """A target whose route (or second opinion) changed is transferred again along it (all its
        landmarks)."""
        m = self.model
        if m.source is None or info.source_key != m.source.key:
            return
        names = {t.mesh.key: t.mesh.name for t in m.targets}
        for key, via, opinions in info.routes:
            i = m.target_index(key)
            if i < 0 or any(k not in names for k in opinions):
                continue
            t = m.targets[i]
            if self._shares_triangulation(i):
                continue
            self._set_target_title(i, None if via is None else names[via])
            if (t.route, t.opinions) != (via, opinions):
                t.route, t.opinions = via, opinions
                on_main = tuple(x for x in self._landmark_tuples() if x[2].face < len(m.source.F))
                for label, _, _ in on_main:  # (the answers on other parts do not go through routes)
                    t.versions.pop(label, None)
                self._submit_transfers(i, on_main)

    def cancel(self) -> None:
        self.worker.cancel_all()
        self._pending_jobs.clear()
        for v in self._target_views:
            v.set_progress(None)
        self.status_text.setText("cancelled")
        self._update_busy()

    def _update_busy(self) -> None:
        busy = bool(self._pending_jobs)
        self.status_progress.setVisible(busy)
        self.cancel_button.setVisible(busy)
        if not busy:
            self.status_progress.setValue(0)

    def _on_job_finished(self, job) -> None:
        self._pending_jobs.discard(job)
        if isinstance(job, PrepareJob | TransferJob | PartTransferJob):
            i = self._job_target(job)
            if 0 <= i < len(self._target_views) and not self._pending_for(i):
                self._target_views[i].set_progress(None)
        self._update_busy()
        # Drawing a selected landmark's graph (a PathsJob) is no news: the status line keeps what
        # it said (a review's position, an accepted alternative).
        if not self._pending_jobs and not job.cancelled.is_set() and not isinstance(job, PathsJob | ForgetJob):
            self.status_text.setText("ready")

    def _job_target(self, job) -> int:
        key = job.target_key if isinstance(job, TransferJob | PartTransferJob) else job.mesh.key
        return self.model.target_index(key)

    def _on_worker_restarted(self) -> None:
        """The worker process lost its state: prepare everything again."""
        m = self.model
        m.source_prepared = False
        self._routed = None
        for t in m.targets:
            t.prepared = t.ready = False
            t.route, t.opinions = None, ()
        self.run_transfers()

    def _on_worker_failed(self, job, message: str) -> None:
        if job.cancelled.is_set():
            return
        if isinstance(job, PrepareJob):
            i = self.model.target_index(job.mesh.key)
            if i >= 0:
                self.model.targets[i].error = message
                self._target_views[i].set_error(message)
                self.model.target_changed.emit(i)
            elif self.model.source and job.mesh.key == self.model.source.key:
                self.model.source_error = message
                self.source_view.set_error(message)
        elif isinstance(job, TransferJob | PartTransferJob):
            i = self.model.target_index(job.target_key)
            if i >= 0:
                self._target_views[i].set_error(message)
        self.status_text.setText(message)

    def _on_worker_event(self, job, payload) -> None:
        if job.cancelled.is_set():
            return  # queued before the cancel reached the worker: paint nothing
        m = self.model
        if isinstance(payload, Progress):
            i = self._job_target(job) if isinstance(job, PrepareJob | TransferJob | PartTransferJob) else -1
            self._progress_pending[i] = payload.fraction
            self._progress_pending["status"] = (payload.message, payload.fraction)
            if not self._progress_timer.isActive():
                self._progress_timer.start()
        elif isinstance(payload, PreparedInfo):
            if m.source is not None and payload.key == m.source.key:
                m.source_prepared = True
                m.source_features = payload.feature_vertices
                if payload.n_features == 0:
                    m.source_error = "no feature points on the source (a shape without tips, such as a sphere)"
                    self.source_view.set_error(m.source_error)
                self._paint_features(payload.key)
                self.run_transfers()
            else:
                i = m.target_index(payload.key)
                if i < 0:
                    return
                t = m.targets[i]
                t.prepared = True
                t.feature_vertices = payload.feature_vertices
                self._paint_features(payload.key)
                if m.source_prepared and not self._shares_triangulation(i):
                    self._submit_transfers(i, self._landmark_tuples())
                    self._route_family()
        elif isinstance(payload, RouteInfo):
            self._apply_routes(payload)
        elif isinstance(payload, TransferBatch):
            i = m.target_index(payload.target_key)
            if i >= 0 and payload.parts_only:
                m.set_part_results(i, list(payload.results))
                t = m.targets[i]
                self._set_target_title(i, None if t.route is None else self._mesh_name(t.route))
                if payload.note:
                    self.status_text.setText(payload.note)
            elif i >= 0 and not self._shares_triangulation(i):  # (a transfer asked for before the source changed)
                m.set_target_results(i, list(payload.results), payload.error, payload.map_distortion,
                                     payload.repaired_share, payload.descriptor_start)
                t = m.targets[i]
                self._set_target_title(i, None if t.route is None else self._mesh_name(t.route))
            else:
                return
            if m.selected and any(res.label == m.selected for _, res in payload.results):
                self._request_graph_paths(only_key=payload.target_key)
        elif isinstance(payload, Paths):
            self._queue_paint(("paths", payload.mesh_key), lambda: self._paint_paths(payload))

    def _show_progress(self) -> None:
        pending, self._progress_pending = self._progress_pending, {}
        message, fraction = pending.pop("status", (None, 0.0))
        for i, f in pending.items():
            if 0 <= i < len(self._target_views):  # a report that arrives after its job finished shows nothing
                self._target_views[i].set_progress(f if self._pending_for(i) else None)
        if message is not None and self._pending_jobs:
            self.status_text.setText(message)
            self.status_progress.setValue(int(100 * fraction))

    def _pending_for(self, i: int) -> bool:
        return any(isinstance(j, TransferJob | PartTransferJob | PrepareJob) and self._job_target(j) == i
                   for j in self._pending_jobs)

    # -- painting ----------------------------------------------------------------------------------

    def _repaint_all_markers(self) -> None:
        self._queue_paint(("markers", "source"), self._paint_source_markers)
        for i in range(len(self._target_views)):
            self._repaint_target(i)

    def _repaint_target(self, i: int) -> None:
        """Queue a target view for repainting (see :meth:`_queue_paint`)."""
        self._queue_paint(("markers", i), lambda: self._paint_target_now(i))

    def _queue_paint(self, key, paint) -> None:
        """Views are painted one per event-loop turn, the latest request per key winning, so that
        painting many software-rendered views never blocks the event loop for long."""
        self._paint_queue[key] = paint
        if not self._paint_timer.isActive():
            self._paint_timer.start(0)

    def _paint_next(self) -> None:
        if self._paint_queue:
            key = next(iter(self._paint_queue))
            self._paint_queue.pop(key)()
        if not self._paint_queue:
            self._paint_timer.stop()

    def _paint_source_markers(self) -> None:
        m = self.model
        pts = np.array([lm.point.xyz for lm in m.landmarks]).reshape(-1, 3)
        colors = np.array([label_color(lm.color) for lm in m.landmarks]).reshape(-1, 3)
        self.source_view.set_markers(pts, colors, m.labels(), None, m.index_of(m.selected), self.show_labels)

    def _paint_target_now(self, i: int) -> None:
        m = self.model
        if not (0 <= i < len(self._target_views)):
            return
        view, t = self._target_views[i], m.targets[i]
        pts, colors, labels, sizes = [], [], [], []
        ghosts, ghost_colors, ghost_keys = [], [], []
        sel = -1
        for lm in m.landmarks:
            res = t.results.get(lm.label)
            if res is None or res.point is None:
                continue
            if lm.label == m.selected or self.show_all_alternatives:
                for k, (alt, _conf, _kind) in enumerate(res.alternatives):
                    ghosts.append(alt.xyz)
                    ghost_colors.append(label_color(lm.color))
                    ghost_keys.append((lm.label, k))
            if lm.label == m.selected:
                sel = len(pts)
            pts.append(res.point.xyz)
            colors.append(label_color(lm.color))
            labels.append(lm.label)
            sizes.append(0.55 + 0.6 * res.confidence)  # confidence shown as marker size
        view.set_ghosts(np.array(ghosts).reshape(-1, 3), np.array(ghost_colors).reshape(-1, 3), ghost_keys,
                        render=False)
        view.set_markers(np.array(pts).reshape(-1, 3), np.array(colors).reshape(-1, 3), labels, np.array(sizes),
                         sel, self.show_labels)
        failed = [res for res in t.results.values() if res.point is None and res.diagnostics.get("chosen") != MISSING]
        view.set_error(t.error or (failed[0].status if failed and len(failed) == len(t.results) else None))

    def _on_selection(self, label: str) -> None:
        self._repaint_all_markers()
        self._request_graph_paths()

    def _request_graph_paths(self, only_key: str | None = None) -> None:
        """The minimal graph of the selected landmark, as geodesic paths, on the source and every
        target (or only on target ``only_key``, whose result just arrived)."""
        m = self.model
        label = m.selected
        if not label or m.source is None:
            for v in self._all_views():
                v.set_lines([])
            return
        source_nodes, source_from = None, None
        for t in m.targets:
            res = t.results.get(label)
            if res is None or res.point is None:
                continue
            if source_nodes is None and len(res.graph_source):
                source_nodes, source_from = res.graph_source, t.mesh.key
            if only_key in (None, t.mesh.key):
                pairs = _complete_pairs(res.graph_target)
                self._submit(PathsJob(t.mesh.key, f"graph:{label}", t.mesh.whole_V, t.mesh.whole_F, pairs))
        if source_nodes is not None and only_key in (None, source_from):
            pairs = _complete_pairs(source_nodes)
            self._submit(PathsJob(m.source.key, f"graph:{label}", m.source.whole_V, m.source.whole_F, pairs))

    def _paint_paths(self, paths: Paths) -> None:
        m = self.model
        if paths.tag.startswith("graph:") and paths.tag[6:] != m.selected:
            return  # stale: the selection changed meanwhile
        view = self._view_for(paths.mesh_key)
        if view is None:
            return
        if paths.tag.startswith("full:"):
            view.set_lines(paths.polylines, color=(0.9, 0.45, 0.1))
        else:
            view.set_lines(paths.polylines)

    def _mesh_name(self, key: str) -> str:
        i = self.model.target_index(key)
        return self.model.targets[i].mesh.name if i >= 0 else "?"

    def _view_for(self, key: str):
        if self.model.source is not None and key == self.model.source.key:
            return self.source_view
        i = self.model.target_index(key)
        return self._target_views[i] if i >= 0 else None

    def _paint_features(self, only_key: str | None = None) -> None:
        m = self.model
        meshes = [(self.source_view, m.source, m.source_features)] + [
            (v, t.mesh, t.feature_vertices) for v, t in zip(self._target_views, m.targets, strict=True)]
        for view, mesh, fv in meshes:
            if mesh is None or (only_key is not None and mesh.key != only_key):
                continue
            show = self.show_features and fv is not None
            view.set_features(np.asarray(mesh.V)[fv] if show else None)
            if self.show_full_graph and fv is not None and not m.selected:
                self._submit(PathsJob(mesh.key, "full:", mesh.whole_V, mesh.whole_F, _complete_pairs(fv)))

    # -- user actions -----------------------------------------------------------------------------

    def _on_surface_clicked(self, point: SurfacePoint) -> None:
        label = self.model.add_landmark(point)
        self.model.select(label)

    def _on_marker_dropped(self, label: str, point: SurfacePoint) -> None:
        self.model.move_landmark(label, point)

    def delete_selected(self) -> None:
        if self.model.selected:
            self.model.delete_landmark(self.model.selected)

    def _rename_selected(self) -> None:
        r = self.model.index_of(self.model.selected)
        if r >= 0:
            self.table.editItem(self.table.item(r, 0))

    def _toggle_labels(self, on: bool) -> None:
        self.show_labels = on
        self._repaint_all_markers()

    def _toggle_features(self, on: bool) -> None:
        self.show_features = on
        self._paint_features()

    def _toggle_full_graph(self, on: bool) -> None:
        self.show_full_graph = on
        if on:
            self.model.select("")
            self._paint_features()
        else:
            for v in self._all_views():
                v.set_lines([])

    def _toggle_all_alternatives(self, on: bool) -> None:
        self.show_all_alternatives = on
        self._repaint_all_markers()

    def _accept_alternative(self, target_key: str, label: str, k: int) -> None:
        """A click on a ghost marker: that position becomes the answer on that target (undoable)."""
        i = self.model.target_index(target_key)
        if self.model.accept_alternative(i, label, k):
            self.status_text.setText(f"{label} on {self.model.targets[i].mesh.name}: alternative accepted "
                                     "(Ctrl+Z to undo)")

    def _place_by_hand(self, target_key: str, label: str, point: SurfacePoint) -> None:
        """A landmark dragged on a target: the user's position becomes its answer there (undoable)."""
        i = self.model.target_index(target_key)
        if self.model.place_on_target(i, label, point):
            self.status_text.setText(f"{label} on {self.model.targets[i].mesh.name}: placed by hand (Ctrl+Z to undo)")

    def _toggle_link(self, on: bool) -> None:
        self.linked_cameras = on
        self._link_cameras()

    def _all_views(self) -> list[MeshView]:
        return [self.source_view, *self._target_views]

    def _link_cameras(self) -> None:
        """Linked: every view looks from the same direction, each framing its own mesh."""
        for v in self._all_views():
            if not getattr(v, "_camera_linked_observer", None):
                v._camera_linked_observer = True
                iren = v.plotter.iren.interactor
                iren.AddObserver("InteractionEvent", lambda *_, v=v: self._sync_from(v))
                iren.AddObserver("MouseWheelForwardEvent", lambda *_, v=v: self._sync_later(v))
                iren.AddObserver("MouseWheelBackwardEvent", lambda *_, v=v: self._sync_later(v))
                v.resized.connect(self._sync_after_resize)
        if self.linked_cameras:
            self._sync_from(self.source_view)

    def _sync_later(self, leader: MeshView) -> None:
        QtCore.QTimer.singleShot(0, lambda: self._sync_from(leader))

    def _sync_after_resize(self) -> None:
        """Views resized (a target added, the window resized): linked, their framing follows the
        source's again for their new shapes; once for all of them."""
        if self.linked_cameras and not self._sync_pending:
            self._sync_pending = True
            QtCore.QTimer.singleShot(0, self, self._sync_resized)

    def _sync_resized(self) -> None:
        self._sync_pending = False
        self._sync_from(self.source_view)

    def _sync_from(self, leader: MeshView) -> None:
        """Every other view looks from the leader's direction, at its own mesh, as near as the
        leader is to its own relative to what frames it (so a tall view does not cut a mesh off
        where a wide one would not)."""
        if not self.linked_cameras or leader.V is None:
            return
        cam = leader.plotter.renderer.GetActiveCamera()
        c0, r0 = bounding_sphere(leader.V)
        direction = np.array(cam.GetDirectionOfProjection())
        up = cam.GetViewUp()
        angle = cam.GetViewAngle()
        zoom = cam.GetDistance() / max(leader.fit_distance(r0, angle), 1e-12)
        offset = (np.array(cam.GetFocalPoint()) - c0) / max(r0, 1e-12)
        for v in self._all_views():
            if v is leader or v.V is None:
                continue
            c, r = bounding_sphere(v.V)
            other = v.plotter.renderer.GetActiveCamera()
            focal = c + offset * r
            other.SetFocalPoint(*focal)
            other.SetPosition(*(focal - direction * zoom * v.fit_distance(r, angle)))
            other.SetViewUp(*up)
            other.SetViewAngle(cam.GetViewAngle())
            v.plotter.renderer.ResetCameraClippingRange()
            v.plotter.render()

    def review_step(self, step: int = 1) -> tuple[int, str, float] | None:
        """Go to the next (``step`` 1) or previous (-1) answer of the review queue (the least
        confident tenth, :meth:`SessionModel.review_queue`), wrapping around: select its
        landmark and turn every view to where that landmark is on its mesh.

        Returns
        -------
        (target index, label, confidence) or None
            The answer now under review; None when no answer is waiting for review.
        """
        queue = self.model.review_queue()
        if not queue:
            self.status_text.setText("Nothing to review: no answer of the engine is waiting to be checked")
            return None
        keys = [(i, label) for i, label, _ in queue]
        if self._review_at in keys:
            pos = (keys.index(self._review_at) + step) % len(queue)
        else:
            pos = 0 if step > 0 else len(queue) - 1
        i, label, conf = queue[pos]
        self._review_at = (i, label)
        self.model.select(label)
        self.focus_on(label)
        self.status_text.setText(
            f"Review {pos + 1} of {len(queue)} left in the least confident tenth of the answers: {label} on "
            f"{self.model.targets[i].mesh.name}, confidence {conf:.2f}. N: next, Shift+N: previous, "
            f"Y: keep it")
        return queue[pos]

    def confirm_reviewed(self) -> tuple[int, str, float] | None:
        """Keep the answer under review as it is (:meth:`SessionModel.confirm_on_target`, undoable)
        and go on to the next one.

        Returns
        -------
        (target index, label, confidence) or None
            The next answer under review.
        """
        return self._conclude_review(self.model.confirm_on_target)

    def mark_reviewed_missing(self) -> tuple[int, str, float] | None:
        """Mark the landmark under review missing on its target
        (:meth:`SessionModel.mark_missing_on_target`, undoable: a damaged specimen, a part it
        lacks) and go on to the next one; returns as :meth:`confirm_reviewed`."""
        return self._conclude_review(self.model.mark_missing_on_target)

    def _conclude_review(self, decide) -> tuple[int, str, float] | None:
        """``decide(target index, label)`` on the answer under review, then the next one."""
        if self._review_at is None:
            return self.review_step(1)
        keys = [(i, label) for i, label, _ in self.model.review_queue()]
        pos = keys.index(self._review_at) if self._review_at in keys else 0
        if not decide(*self._review_at):
            return self.review_step(1)
        queue = self.model.review_queue()
        if not queue:
            self._review_at = None
            self.status_text.setText("Reviewed: no answer of the least confident tenth is left unchecked")
            return None
        i, label, _ = queue[min(pos, len(queue) - 1)]  # the one after it has taken its place
        self._review_at = (i, label)
        return self.review_step(0)

    def focus_on(self, label: str, closer: float = 2.0) -> None:
        """Turn every view to where ``label`` is on its mesh (:meth:`MeshView.look_at`)."""
        lm = self.model.landmark(label)
        spots = [(self.source_view, lm.point if lm else None)]
        for t, view in zip(self.model.targets, self._target_views, strict=False):
            res = t.results.get(label)
            spots.append((view, res.point if res is not None else None))
        for view, point in spots:
            if point is not None and view.V is not None:
                view.look_at(point, closer)

    def reset_views(self) -> None:
        for v in self._all_views():
            v.reset_camera()
        if self.linked_cameras:
            self._sync_from(self.source_view)

    def eventFilter(self, obj, event):
        if event.type() == QtCore.QEvent.Resize and obj is self.target_scroll.viewport():
            QtCore.QTimer.singleShot(0, self, self._layout_targets)  # not from inside the resize itself
        return super().eventFilter(obj, event)

    def showEvent(self, event):
        super().showEvent(event)
        if not getattr(self, "_shown_once", False):
            self._shown_once = True
            QtCore.QTimer.singleShot(0, self.reset_views)
            QtCore.QTimer.singleShot(0, lambda: [v.warm_up() for v in self._all_views()])

    def report_error(self, text: str) -> None:
        self.status_text.setText(text)
        if os.environ.get("LTMG_APP_NO_DIALOGS"):
            log.warning(text)
            self.last_error = text
            return
        QtWidgets.QMessageBox.warning(self, "ltmg", text)

    # -- files ------------------------------------------------------------------------------------

    def _ask_source(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open source mesh", "", MESH_FILTER)
        if path:
            self.load_source(path)

    def _ask_targets(self) -> None:
        paths, _ = QtWidgets.QFileDialog.getOpenFileNames(self, "Add target meshes", "", MESH_FILTER)
        if paths:
            self.add_targets(paths)

    def _ask_import(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Import landmarks", "", LANDMARK_FILTER)
        if path:
            self.import_landmarks(path)

    def _ask_export(self) -> None:
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Export landmarks", "landmarks.csv", "CSV (*.csv)")
        if path:
            self.export_landmarks(path)

    def _ask_open_session(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open session", "", "ltmg session (*.json)")
        if path:
            self.open_session(path)

    def _ask_save_session(self) -> None:
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Save session", "session.ltmg.json", "JSON (*.json)")
        if path:
            self.model.save(path)

    def _ask_screenshot(self) -> None:
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Save screenshot", "ltmg.png", "PNG (*.png)")
        if path:
            self.save_screenshot(path)

    def _ask_params(self) -> None:
        dlg = ParamsDialog(self.model.params, self)
        if dlg.exec() == QtWidgets.QDialog.Accepted:
            self.apply_params(dlg.params())

    def apply_params(self, params: Params) -> None:
        if params == self.model.params:
            return
        self.worker.cancel_all()
        self._pending_jobs.clear()
        self.model.set_params(params)
        self._repaint_all_markers()
        self.run_transfers()

    def export_landmarks(self, path: str) -> list[str]:
        """One CSV with every mesh, plus .fcsv, .mrk.json and .pp per mesh next to it, and every
        mesh in one .tps and one Morphologika file (the source first, missing landmarks NA)."""
        m = self.model
        rows, written = [], []
        per_mesh: list[tuple[MeshEntry, list[NamedPoint]]] = []
        if m.source is not None:
            pts = []
            for lm in m.landmarks:
                rows.append(_export_row(m.source, lm.label, lm.point, 1.0))
                pts.append(NamedPoint(lm.label, tuple(map(float, lm.point.xyz))))
            per_mesh.append((m.source, pts))
        for t in m.targets:
            pts = []
            for lm in m.landmarks:
                res = t.results.get(lm.label)
                if res is None or res.point is None:
                    continue
                rows.append(_export_row(t.mesh, lm.label, res.point, res.confidence))
                pts.append(NamedPoint(lm.label, tuple(map(float, res.point.xyz))))
            per_mesh.append((t.mesh, pts))
        try:
            atomic_write_text(path, format_rows(EXPORT_COLUMNS, rows))
            written.append(path)
            folder = os.path.dirname(os.path.abspath(path))
            for mesh, pts in per_mesh:
                if not pts:
                    continue
                stem = os.path.splitext(mesh.name)[0]
                for ext in (".fcsv", ".mrk.json", ".pp"):
                    out = os.path.join(folder, stem + ext)
                    write_landmarks(out, pts, mesh_name=mesh.name)
                    written.append(out)
            if m.source is not None and m.landmarks:
                specimens = []
                for mesh, pts in per_mesh:  # the source first; a landmark a target lacks is None
                    xyz = {p.label: p.xyz for p in pts}
                    specimens.append((os.path.splitext(mesh.name)[0], [xyz.get(lm.label) for lm in m.landmarks]))
                stem = os.path.splitext(path)[0]
                for fmt, out in (("tps", stem + ".tps"), ("morphologika", stem + ".morphologika.txt")):
                    atomic_write_text(out, format_specimens(specimens, fmt))
                    written.append(out)
        except OSError as exc:
            self.report_error(f"cannot write {path}: {exc.strerror or exc}")
        self.status_text.setText(f"exported {len(rows)} landmarks to {len(written)} files")
        return written

    def save_screenshot(self, path: str) -> bool:
        for v in self._all_views():
            v.plotter.render()
        QtWidgets.QApplication.processEvents()
        return self.centralWidget().grab().save(path, "PNG")

    # -- autosave -----------------------------------------------------------------------------------

    def autosave(self, *_) -> None:
        if not self.autosave_path or self.model.source is None:
            return
        try:
            os.makedirs(os.path.dirname(os.path.abspath(self.autosave_path)), exist_ok=True)
            self.model.save(self.autosave_path)
        except OSError as exc:
            log.warning("autosave failed: %s", exc)

    def _offer_restore(self) -> None:
        if self.model.source is not None or not os.path.isfile(self.autosave_path):
            return
        try:
            read_session(self.autosave_path)
        except ValueError:
            return
        answer = QtWidgets.QMessageBox.question(
            self, "ltmg", "Restore the session that was open last time?",
            QtWidgets.QMessageBox.Yes | QtWidgets.QMessageBox.No)
        if answer == QtWidgets.QMessageBox.Yes:
            self.open_session(self.autosave_path)

    # -- drag and drop -------------------------------------------------------------------------------

    def dragEnterEvent(self, event):
        if event.mimeData().hasUrls():
            event.acceptProposedAction()

    def dropEvent(self, event):
        paths = [u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()]
        self.open_paths(paths)

    def open_paths(self, paths) -> None:
        meshes = [p for p in paths if p.lower().endswith(MESH_EXTENSIONS)]
        marks = [p for p in paths if p.lower().endswith((*LANDMARK_EXTENSIONS, ".json"))]
        if meshes and self.model.source is None and self.load_source(meshes[0]):
            meshes = meshes[1:]
        if meshes:
            self.add_targets(meshes)
        for p in marks:
            self.import_landmarks(p)

    def closeEvent(self, event):
        self.autosave()
        self.worker.stop()
        for v in self._all_views():
            v.plotter.close()
        super().closeEvent(event)


def _export_row(mesh: MeshEntry, label: str, point: SurfacePoint, confidence: float) -> dict:
    """A row of the exported CSV: ``face`` numbered on the part the point lies on (``part``: 0
    for the largest, as ``ltmg transfer`` writes them)."""
    part, local = mesh.numbering.to_part(point)
    x, y, z = point.xyz
    b0, b1, b2 = point.bary
    return {"mesh": mesh.path, "label": label, "x": x, "y": y, "z": z, "face": local.face, "b0": b0, "b1": b1,
            "b2": b2, "confidence": confidence, "part": part}


def _complete_pairs(vertices) -> tuple[tuple[int, int], ...]:
    v = [int(x) for x in np.asarray(vertices).ravel()]
    return tuple((v[i], v[j]) for i in range(len(v)) for j in range(i + 1, len(v)))
