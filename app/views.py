"""3D viewports: a mesh with landmark markers, graphs and messages painted on it (GUI thread only)."""

from __future__ import annotations

import numpy as np
import pyvista as pv
from pyvistaqt import QtInteractor
from qtpy import QtCore, QtGui, QtWidgets
from vtkmodules.vtkInteractionStyle import vtkInteractorStyleTrackballCamera
from vtkmodules.vtkRenderingCore import vtkCellPicker

from ltmg_core.surface import SurfacePoint, closest_points_on_triangles

# Distinct colours for landmark labels (Glasbey-like), cycled by creation order.
PALETTE = np.array([
    [230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
    [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [220, 190, 255], [170, 110, 40],
    [255, 250, 200], [128, 0, 0], [170, 255, 195], [128, 128, 0], [255, 215, 180], [0, 0, 128],
    [255, 225, 25], [128, 128, 128],
], dtype=float) / 255.0

MESH_COLOR = (0.86, 0.84, 0.80)
#: The mesh's other connected parts: shown, but the engine here works on the largest only.
OTHER_PARTS_COLOR = (0.66, 0.70, 0.76)
GRAPH_COLOR = (0.15, 0.35, 0.95)
FEATURE_COLOR = (0.95, 0.2, 0.2)


def label_color(index: int) -> np.ndarray:
    return PALETTE[index % len(PALETTE)]


def bounding_sphere(V) -> tuple[np.ndarray, float]:
    """Centre and radius of the sphere around a mesh's bounding box."""
    lo, hi = np.min(V, axis=0), np.max(V, axis=0)
    return 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))


def _faces_array(F: np.ndarray) -> np.ndarray:
    return np.hstack([np.full((len(F), 1), 3, dtype=np.int64), F.astype(np.int64)]).ravel()


class ProgressBar(QtWidgets.QWidget):
    """A plain progress bar. ``QProgressBar.setValue`` repaints synchronously, which flushes the
    whole window (with its OpenGL children) and costs ~10 ms per call in software rendering; this
    one only schedules a repaint, so a burst of progress reports costs one paint."""

    def __init__(self, height: int = 8, parent=None):
        super().__init__(parent)
        self._value = 0
        self.setFixedHeight(height)
        self.setMinimumWidth(60)

    def value(self) -> int:
        return self._value

    def setValue(self, value: int) -> None:  # the QProgressBar name
        value = int(min(100, max(0, value)))
        if value != self._value:
            self._value = value
            self.update()

    def paintEvent(self, event):
        p = QtGui.QPainter(self)
        r = self.rect().adjusted(0, 0, -1, -1)
        p.setPen(QtGui.QColor("#9a9a9a"))
        p.setBrush(QtGui.QColor("#ececec"))
        p.drawRect(r)
        p.setPen(QtCore.Qt.NoPen)
        p.setBrush(QtGui.QColor("#3a7bd5"))
        p.drawRect(QtCore.QRect(r.left() + 1, r.top() + 1, int((r.width() - 1) * self._value / 100), r.height() - 1))
        p.end()


class MeshView(QtWidgets.QFrame):
    """One mesh in a pyvistaqt viewport, with its name, progress and errors shown in place.

    A click (no camera drag) on a ghost marker emits :attr:`ghost_clicked`, on a landmark marker
    :attr:`marker_clicked`. A press on a landmark marker emits :attr:`marker_pressed` and drags
    it along the surface; where it is let go, :attr:`marker_dropped` (a target's view: the user
    places that landmark there by hand).
    """

    ghost_clicked = QtCore.Signal(str, int)  # label, alternative index
    marker_clicked = QtCore.Signal(str)      # label
    marker_pressed = QtCore.Signal(str)              # label
    marker_dropped = QtCore.Signal(str, object)      # label, SurfacePoint
    resized = QtCore.Signal()                        # the viewport has its new size
    close_requested = QtCore.Signal()                # its close button (a target's view)

    def __init__(self, title: str = "", parent=None, min_size=(280, 220), closable: bool = False):
        super().__init__(parent)
        self.setFrameShape(QtWidgets.QFrame.StyledPanel)
        self.setMinimumSize(*min_size)
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(1, 1, 1, 1)
        layout.setSpacing(1)
        # The header (name, progress) sits outside the 3D area: updating it must not re-render VTK.
        header = QtWidgets.QHBoxLayout()
        header.setContentsMargins(4, 0, 4, 0)
        self.title = QtWidgets.QLabel(title, self)
        self.title.setStyleSheet("color: #222;")
        self.progress = ProgressBar(8, self)
        self.progress.setFixedWidth(90)
        self.progress.setVisible(False)
        header.addWidget(self.title, 1)
        header.addWidget(self.progress, 0)
        self.close_button = None
        if closable:
            self.close_button = QtWidgets.QToolButton(self)
            self.close_button.setText("\u00d7")
            self.close_button.setAutoRaise(True)
            self.close_button.setToolTip("Remove this target from the session")
            self.close_button.clicked.connect(self.close_requested)
            header.addWidget(self.close_button, 0)
        layout.addLayout(header)
        # No periodic re-render (pyvistaqt renders every view 5 times a second by default, which
        # saturates the GUI thread with nine software-rendered views): we render on change.
        self.plotter = QtInteractor(self, auto_update=False)
        self.plotter.set_background("white")
        self.style = self._make_style()
        self.plotter.iren.style = self.style
        layout.addWidget(self.plotter.interactor, 1)
        self.message = QtWidgets.QLabel("", self)
        self.message.setWordWrap(True)
        self.message.setAlignment(QtCore.Qt.AlignCenter)
        self.message.setStyleSheet("background: rgba(255,235,235,230); color: #a00000; padding: 6px;")
        self.message.hide()
        self.V = self.F = None
        self.main_faces = 0
        self._triangle_frames = None
        self.mesh_actor = None
        self.others_actor = None
        self._marker_actor = None
        self._label_actor = None
        self._line_actor = None
        self._feature_actor = None
        self._ghost_actor = None
        self._warm_kinds: set[str] = set()
        self.ghost_points = np.zeros((0, 3))
        self.ghost_keys: list[tuple[str, int]] = []
        self.marker_points = np.zeros((0, 3))
        self.marker_labels: list[str] = []
        self.marker_radius = 1.0
        self._framed: tuple | None = None  # the camera as last framed automatically
        self._reframe_pending = False

    def showEvent(self, event):
        super().showEvent(event)
        # After the first paint, when the OpenGL context exists.
        QtCore.QTimer.singleShot(150, self._warm_up)

    def warm_up(self) -> None:
        """See :meth:`_warm_up`; call once the view is on screen."""
        self._warm_up()

    def _warm_up(self) -> None:
        """Draw a marker, a label, a line, a feature point and a ghost once, as soon as the view is
        on screen: the first draw of each compiles its shaders (a few hundred milliseconds in
        software rendering), which would otherwise stall the window when the first results arrive.
        One render with all of them, and the clean-up render one event-loop turn later."""
        if getattr(self, "_warmed", True) or self._warm_kinds or self.V is None or not self.isVisible():
            return
        if len(self.marker_points):
            self._warmed = True
            return  # already drawing markers: nothing left to warm
        p = np.asarray(self.V[:2], dtype=float)
        self.set_markers(p[:1], np.ones((1, 3)), [" "], render=False)
        self.set_lines([p], render=False)
        self.set_features(p[:1], render=False)
        self.set_ghosts(p[:1], np.ones((1, 3)), None, render=False)
        self._warm_kinds = {"markers", "lines", "features", "ghosts"}  # a real paint takes its kind out
        self.plotter.render()
        QtCore.QTimer.singleShot(0, self._end_warm_up)

    def _end_warm_up(self) -> None:
        kinds, self._warm_kinds = self._warm_kinds, set()
        if "markers" in kinds:
            self.set_markers(np.zeros((0, 3)), np.zeros((0, 3)), [], render=False)
        if "lines" in kinds:
            self.set_lines([], render=False)
        if "features" in kinds:
            self.set_features(None, render=False)
        if "ghosts" in kinds:
            self.set_ghosts(np.zeros((0, 3)), np.zeros((0, 3)), None, render=False)
        self._warmed = True
        self.plotter.render()

    @property
    def warmed(self) -> bool:
        """Whether the first draw (shader compilation) is behind this view."""
        return getattr(self, "_warmed", True)

    # -- layout of the overlays -------------------------------------------------------------

    def resizeEvent(self, event):
        super().resizeEvent(event)
        w, h = self.width(), self.height()
        self.message.setGeometry(10, h // 2 - 40, w - 20, 80)
        if not self._reframe_pending:  # once the viewport has its new size
            self._reframe_pending = True
            QtCore.QTimer.singleShot(0, self, self._reframe_if_untouched)

    def set_title(self, text: str) -> None:
        self.title.setText(text)

    def set_progress(self, fraction: float | None) -> None:
        if fraction is None or fraction >= 1.0:
            self.progress.setVisible(False)
        else:
            self.progress.setValue(int(100 * max(0.0, fraction)))
            self.progress.setVisible(True)

    def set_error(self, text: str | None) -> None:
        if text:
            self.message.setText(text)
            self.message.show()
            self.message.raise_()
        else:
            self.message.hide()

    # -- painting -------------------------------------------------------------------------------

    def _make_style(self):
        """The interactor style: camera, clicks, and landmarks dragged along the surface."""
        return _DragStyle(self)

    def set_mesh(self, V: np.ndarray, F: np.ndarray, main_faces: int | None = None) -> None:
        """Show a mesh: its first ``main_faces`` faces (default all: its largest connected part,
        which the engine matches), and after them its other parts in another colour (a mandible
        beside a skull: :class:`~ltmg_core.parts.PartNumbering`'s whole mesh). Points picked on
        either are points of the whole mesh."""
        for name in ("mesh", "others", "markers", "labels", "graph", "features", "ghosts"):
            self.plotter.remove_actor(name, render=False)
        self._marker_actor = self._label_actor = self._line_actor = self._feature_actor = None
        self._ghost_actor = None
        self.ghost_points, self.ghost_keys = np.zeros((0, 3)), []
        self.V, self.F = V, F
        self.main_faces = len(F) if main_faces is None else int(main_faces)
        self._triangle_frames = None  # for look_at's line-of-sight tests, made on first use
        main_F = np.asarray(F)[:self.main_faces]
        main_vertices = int(main_F.max()) + 1  # the largest part's vertices come first
        mesh = pv.PolyData(np.asarray(V, dtype=float)[:main_vertices], _faces_array(main_F))
        self.mesh_actor = self.plotter.add_mesh(mesh, color=MESH_COLOR, smooth_shading=True,
                                                split_sharp_edges=False, pickable=True, name="mesh")
        self.others_actor = None
        if self.main_faces < len(F):
            others = pv.PolyData(np.asarray(V, dtype=float)[main_vertices:],
                                 _faces_array(np.asarray(F)[self.main_faces:] - main_vertices))
            self.others_actor = self.plotter.add_mesh(others, color=OTHER_PARTS_COLOR, smooth_shading=True,
                                                      split_sharp_edges=False, pickable=True, name="others")
        # Sized by the largest part: a mandible set apart from its skull does not make them larger.
        self.marker_radius = 0.015 * float(np.linalg.norm(np.ptp(np.asarray(V)[:main_vertices], axis=0)))
        self._frame()
        self._warmed = False
        if self.isVisible():
            QtCore.QTimer.singleShot(150, self._warm_up)
        self.plotter.render()

    def set_markers(self, points: np.ndarray, colors: np.ndarray, labels: list[str], sizes: np.ndarray | None = None,
                    selected: int = -1, show_labels: bool = True, render: bool = True) -> None:
        """Landmark spheres coloured per label, scaled by ``sizes`` (1 = nominal)."""
        self._last_colors, self._last_sizes, self._last_show_labels = np.asarray(colors), sizes, show_labels
        self._warm_kinds.discard("markers")
        for name in ("markers", "labels"):
            self.plotter.remove_actor(name, render=False)
        self.marker_points = np.asarray(points, dtype=float).reshape(-1, 3)
        self.marker_labels = list(labels)
        if len(self.marker_points):
            sizes = np.ones(len(self.marker_points)) if sizes is None else np.asarray(sizes, dtype=float)
            sizes = sizes.copy()
            if 0 <= selected < len(sizes):
                sizes[selected] *= 1.6
            cloud = pv.PolyData(self.marker_points)
            cloud["size"] = sizes * self.marker_radius
            cloud["rgb"] = (np.asarray(colors) * 255).astype(np.uint8)
            glyphs = cloud.glyph(geom=pv.Sphere(radius=1.0, theta_resolution=12, phi_resolution=12),
                                 scale="size", orient=False)
            self._marker_actor = self.plotter.add_mesh(glyphs, scalars="rgb", rgb=True, name="markers",
                                                       pickable=False, render=False, reset_camera=False)
            if show_labels:
                self._label_actor = self.plotter.add_point_labels(
                    self.marker_points, self.marker_labels, font_size=11, point_size=1, shape_opacity=0.5,
                    always_visible=True, name="labels", render=False, show_points=False, pickable=False,
                    reset_camera=False)
        if render:
            self.plotter.render()

    def set_ghosts(self, points: np.ndarray, colors: np.ndarray, keys=None, render: bool = True) -> None:
        """Alternative positions, drawn as translucent spheres; ``keys[i]`` is what a click on
        ghost ``i`` reports (label, alternative index)."""
        self._warm_kinds.discard("ghosts")
        if self._ghost_actor is None and not len(points):
            return  # nothing shown, nothing to show
        self.plotter.remove_actor("ghosts", render=False)
        self._ghost_actor = None
        self.ghost_points = np.asarray(points, dtype=float).reshape(-1, 3)
        self.ghost_keys = list(keys) if keys is not None else [("", i) for i in range(len(self.ghost_points))]
        if len(points):
            cloud = pv.PolyData(self.ghost_points)
            cloud["rgb"] = (np.asarray(colors) * 255).astype(np.uint8)
            glyphs = cloud.glyph(geom=pv.Sphere(radius=self.marker_radius * 0.9), orient=False, scale=False)
            self._ghost_actor = self.plotter.add_mesh(glyphs, scalars="rgb", rgb=True, opacity=0.5,
                                                      name="ghosts", pickable=False, render=False,
                                                      reset_camera=False)
        if render:
            self.plotter.render()

    def set_lines(self, polylines, color=GRAPH_COLOR, render: bool = True) -> None:
        self._warm_kinds.discard("lines")
        polylines = [np.asarray(p, dtype=float) for p in polylines if len(p) >= 2]
        if self._line_actor is None and not polylines:
            return  # nothing shown, nothing to show: no re-render
        self.plotter.remove_actor("graph", render=False)
        self._line_actor = None
        if polylines:
            pts = np.vstack(polylines)
            cells, start = [], 0
            for p in polylines:
                cells.append(np.r_[len(p), np.arange(start, start + len(p))])
                start += len(p)
            lines = pv.PolyData(pts, lines=np.concatenate(cells))
            self._line_actor = self.plotter.add_mesh(lines, color=color, line_width=3, name="graph",
                                                     pickable=False, render=False, reset_camera=False)
        if render:
            self.plotter.render()

    def set_features(self, points: np.ndarray | None, render: bool = True) -> None:
        self._warm_kinds.discard("features")
        if self._feature_actor is None and (points is None or not len(points)):
            return  # nothing shown, nothing to show: no re-render
        self.plotter.remove_actor("features", render=False)
        self._feature_actor = None
        if points is not None and len(points):
            self._feature_actor = self.plotter.add_points(
                np.asarray(points, dtype=float).reshape(-1, 3), color=FEATURE_COLOR, point_size=9,
                render_points_as_spheres=True, name="features", pickable=False, render=False,
                reset_camera=False)
        if render:
            self.plotter.render()

    def reset_camera(self) -> None:
        self._frame()
        self.plotter.render()

    def _frame(self) -> None:
        """The whole mesh in view, for the view's current shape (VTK fits the narrower side)."""
        self.plotter.reset_camera()
        self._framed = self._camera_state()

    def _camera_state(self) -> tuple:
        c = self.plotter.camera
        return (tuple(c.position), tuple(c.focal_point), tuple(c.up), c.view_angle, c.parallel_scale)

    def _reframe_if_untouched(self) -> None:
        """After a resize, frame the mesh again for the new shape, unless the user (or a review
        step) has turned or zoomed the camera since it was framed: a framing made for a wide
        view cuts a wide mesh off in a tall one."""
        self._reframe_pending = False
        if self.V is not None and self._framed == self._camera_state():
            self._frame()
            self.plotter.render()
        self.resized.emit()

    def fit_distance(self, radius: float, view_angle: float) -> float:
        """How far from its centre the camera sees a sphere of this radius just fill the view's
        narrower side, as VTK's ResetCamera frames it (a tall view is fitted by its width)."""
        w, h = self.plotter.interactor.width(), self.plotter.interactor.height()
        half = np.radians(view_angle) / 2.0
        if 0 < w < h:
            half = np.arctan(np.tan(half) * w / h)
        return float(radius / np.sin(half))

    def look_at(self, point: SurfacePoint, closer: float = 2.0) -> None:
        """Turn the camera to a surface point, from outside the surface with nothing of the mesh in
        between: along its normal, else tilted from it, ``closer`` times nearer than the whole
        mesh is framed; where every such line of sight is blocked (a chin under a raised paw),
        from the direction with the longest clear one, nearer than what blocks it."""
        V, F = np.asarray(self.V, dtype=float), np.asarray(self.F)
        corners = V[F[point.face]]
        normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        if not np.linalg.norm(normal) > 0:
            return
        normal /= np.linalg.norm(normal)
        cam = self.plotter.renderer.GetActiveCamera()
        up = np.array(cam.GetViewUp()) - normal * (np.array(cam.GetViewUp()) @ normal)
        if np.linalg.norm(up) < 1e-6:  # looking along the old up: any perpendicular will do
            up = np.cross(normal, np.eye(3)[int(np.argmin(np.abs(normal)))])
        up /= np.linalg.norm(up)
        _, radius = bounding_sphere(V)
        distance = radius / np.sin(np.radians(cam.GetViewAngle()) / 2) / closer
        side = np.cross(up, normal)
        best = (-1.0, normal)
        for tilt in (0.0, 30.0, 55.0, 75.0):
            for azimuth in range(0, 360, 45) if tilt else (0,):
                t, a = np.radians(tilt), np.radians(azimuth)
                direction = np.cos(t) * normal + np.sin(t) * (np.cos(a) * up + np.sin(a) * side)
                clear = self._clear_length(point, direction, distance)
                if clear > best[0]:
                    best = (clear, direction)
                if clear >= distance:
                    break
            if best[0] >= distance:
                break
        clear, direction = best
        distance = distance if clear >= distance else max(0.8 * clear, 1e-3 * radius)
        cam.SetFocalPoint(*point.xyz)
        cam.SetPosition(*(point.xyz + direction * distance))
        cam.SetViewUp(*(up - direction * (up @ direction)))
        self.plotter.renderer.ResetCameraClippingRange()
        self.plotter.render()

    def _clear_length(self, point: SurfacePoint, direction: np.ndarray, length: float) -> float:
        """How far from the point the line along ``direction`` (unit) runs before it meets a face
        other than the point's own (``length`` when it does not within that). Only the faces
        whose bounding sphere the segment passes are tested exactly (Moller-Trumbore): a
        160k-face mesh takes a few milliseconds a line."""
        if self._triangle_frames is None:
            V, F = np.asarray(self.V, dtype=float), np.asarray(self.F)
            v0, e1, e2 = V[F[:, 0]], V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
            centre = v0 + (e1 + e2) / 3.0
            reach = np.sqrt(np.max(np.stack([np.sum((c - centre) ** 2, axis=1) for c in (v0, v0 + e1, v0 + e2)]),
                                   axis=0))
            self._triangle_frames = (v0, e1, e2, centre, reach)
        v0, e1, e2, centre, reach = self._triangle_frames
        origin = np.asarray(point.xyz, dtype=float)
        w = centre - origin
        along = w @ direction
        near = (along > -reach) & (along < length + reach)
        near &= np.einsum("ij,ij->i", w, w) - along**2 <= reach**2
        near[point.face] = False
        idx = np.flatnonzero(near)
        if not len(idx):
            return float(length)
        v0, e1, e2 = v0[idx], e1[idx], e2[idx]
        p = np.cross(direction, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-12 * np.einsum("ij,ij->i", e1, e1)
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = origin - v0
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ direction) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-4 * length) & (t < length)
        return float(t[hit].min()) if hit.any() else float(length)

    # -- screen geometry (used by picking and by tests) --------------------------------------

    def display_position(self, xyz) -> tuple[float, float]:
        """VTK display coordinates (origin bottom-left, device pixels) of a world point."""
        ren = self.plotter.renderer
        ren.SetWorldPoint(*np.asarray(xyz, dtype=float), 1.0)
        ren.WorldToDisplay()
        x, y, _ = ren.GetDisplayPoint()
        return x, y

    def widget_position(self, xyz) -> QtCore.QPoint:
        """Qt widget coordinates (origin top-left, logical pixels) of a world point."""
        x, y = self.display_position(xyz)
        ratio = self.plotter.interactor.devicePixelRatioF()
        h = self.plotter.interactor.height()
        return QtCore.QPoint(round(x / ratio), round(h - y / ratio))

    def pick_surface(self, x: float, y: float) -> SurfacePoint | None:
        """The surface point under display position (x, y): exact face and barycentric coordinates
        on the whole mesh (None off it)."""
        picker = self._pick(x, y)
        if picker is None or picker.GetCellId() < 0:
            return None
        face = picker.GetCellId() + (self.main_faces if picker.GetActor() is self.others_actor else 0)
        if face >= len(self.F):
            return None
        p = np.array(picker.GetPickPosition())
        tri = self.V[self.F[face]]
        bary, _ = closest_points_on_triangles(p[None], tri[None, 0], tri[None, 1], tri[None, 2])
        return SurfacePoint.on(self.V, self.F, face, bary[0])

    def _pick(self, x: float, y: float) -> vtkCellPicker | None:
        """A cell picker that hit the mesh or its other parts (the nearest) at (x, y), or None."""
        if self.mesh_actor is None:
            return None
        picker = vtkCellPicker()
        picker.SetTolerance(1e-4)
        picker.PickFromListOn()
        picker.AddPickList(self.mesh_actor)
        if self.others_actor is not None:
            picker.AddPickList(self.others_actor)
        return picker if picker.Pick(x, y, 0, self.plotter.renderer) else None

    def marker_at(self, x: float, y: float, pixels: float = 10.0) -> int:
        """Index of the marker drawn nearest to display position (x, y), or -1."""
        return self._nearest_drawn(self.marker_points, x, y, pixels)

    def ghost_at(self, x: float, y: float, pixels: float = 10.0) -> int:
        """Index of the ghost marker drawn nearest to display position (x, y), or -1."""
        return self._nearest_drawn(self.ghost_points, x, y, pixels)

    def _nearest_drawn(self, points: np.ndarray, x: float, y: float, pixels: float) -> int:
        if not len(points):
            return -1
        ratio = self.plotter.interactor.devicePixelRatioF()
        pos = np.array([self.display_position(p) for p in points])
        d = np.hypot(pos[:, 0] - x, pos[:, 1] - y)
        i = int(np.argmin(d))
        return i if d[i] <= pixels * ratio else -1

    def drag_preview(self, index: int, point: SurfacePoint) -> None:
        """Move a marker while it is dragged, without touching the model (one undo step on drop)."""
        if self._marker_actor is None:
            return
        pts = self.marker_points.copy()
        pts[index] = point.xyz
        self.set_markers(pts, self._last_colors, self.marker_labels, self._last_sizes, index, self._last_show_labels)

    def released_without_drag(self, index: int, x: float, y: float) -> None:
        """A marker pressed and let go where it was: a click on it."""
        self.marker_clicked.emit(self.marker_labels[index])

    def clicked_at(self, x: float, y: float) -> None:
        """A click without camera motion at display position (x, y)."""
        g = self.ghost_at(x, y)
        if g >= 0:
            self.ghost_clicked.emit(*self.ghost_keys[g])
            return
        i = self.marker_at(x, y)
        if i >= 0:
            self.marker_clicked.emit(self.marker_labels[i])


class _ClickStyle(vtkInteractorStyleTrackballCamera):
    """Trackball camera that also reports clicks (press and release without moving)."""

    CLICK_TOLERANCE = 4  # pixels between press and release for a click

    def __init__(self, view: MeshView):
        super().__init__()
        self.view = view
        self.press = None
        self.AddObserver("LeftButtonPressEvent", self._on_press)
        self.AddObserver("LeftButtonReleaseEvent", self._on_release)

    def _on_press(self, obj, event):
        self.press = self.GetInteractor().GetEventPosition()
        self.OnLeftButtonDown()

    def _on_release(self, obj, event):
        x, y = self.GetInteractor().GetEventPosition()
        self.OnLeftButtonUp()
        if self.press is not None and abs(x - self.press[0]) + abs(y - self.press[1]) <= self.CLICK_TOLERANCE:
            self.view.clicked_at(x, y)
        self.press = None


class _DragStyle(_ClickStyle):
    """Trackball camera with clicks, and a press on a landmark drags it along the surface."""

    def __init__(self, view: MeshView):
        super().__init__(view)
        self.dragging = -1
        self.moved = False
        self.AddObserver("MouseMoveEvent", self._on_move)

    def _on_press(self, obj, event):
        x, y = self.GetInteractor().GetEventPosition()
        # A ghost under the cursor wins over a landmark marker (a click takes that alternative).
        i = self.view.marker_at(x, y) if self.view.ghost_at(x, y) < 0 else -1
        if i >= 0:
            self.dragging, self.moved, self.press = i, False, (x, y)
            self.origin = self.view.marker_points.copy()
            self.view.marker_pressed.emit(self.view.marker_labels[i])
            return
        super()._on_press(obj, event)

    def _on_move(self, obj, event):
        if self.dragging >= 0:
            x, y = self.GetInteractor().GetEventPosition()
            if abs(x - self.press[0]) + abs(y - self.press[1]) > self.CLICK_TOLERANCE:
                self.moved = True
            point = self.view.pick_surface(x, y) if self.moved else None
            if point is not None:
                self.view.drag_preview(self.dragging, point)
            return
        self.OnMouseMove()

    def _on_release(self, obj, event):
        if self.dragging >= 0:
            x, y = self.GetInteractor().GetEventPosition()
            i, self.dragging, self.press = self.dragging, -1, None
            if not self.moved:
                self.view.released_without_drag(i, x, y)
                return
            point = self.view.pick_surface(x, y)
            if point is not None:
                self.view.marker_dropped.emit(self.view.marker_labels[i], point)
            elif len(self.origin) == len(self.view.marker_points):  # let go off the surface: put it back
                self.view.set_markers(self.origin, self.view._last_colors, self.view.marker_labels,
                                      self.view._last_sizes, i, self.view._last_show_labels)
            return
        super()._on_release(obj, event)


class SourceView(MeshView):
    """The source mesh: click to place a landmark, drag a landmark to slide it on the surface."""

    surface_clicked = QtCore.Signal(object)          # SurfacePoint

    def __init__(self, parent=None):
        super().__init__("source", parent, min_size=(420, 360))

    def released_without_drag(self, index: int, x: float, y: float) -> None:
        """Let go where it was pressed: the landmark is selected (marker_pressed), nothing moves."""

    def clicked_at(self, x: float, y: float) -> None:
        """A click on the surface places a landmark there (a press on a marker drags it instead)."""
        point = self.pick_surface(x, y)
        if point is not None:
            self.surface_clicked.emit(point)
