"""The landmark table: label (editable), source position, confidence on every target."""

from __future__ import annotations

from qtpy import QtCore, QtGui, QtWidgets

from .model import MISSING, SessionModel
from .views import label_color


class LandmarkTable(QtWidgets.QTableWidget):
    """Mirrors the model; edits go back through the model's undoable operations."""

    def __init__(self, model: SessionModel, parent=None):
        super().__init__(parent)
        self.model = model
        self.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectRows)
        self.setSelectionMode(QtWidgets.QAbstractItemView.SingleSelection)
        self.verticalHeader().setVisible(False)
        self.setAlternatingRowColors(True)
        self._filling = False
        model.landmarks_changed.connect(self.refresh)
        model.meshes_changed.connect(self.refresh)
        model.target_changed.connect(self._refresh_target)
        model.selection_changed.connect(self._select_row)
        self.itemChanged.connect(self._on_item_changed)
        self.itemSelectionChanged.connect(self._on_selection)
        self.setContextMenuPolicy(QtCore.Qt.CustomContextMenu)
        self.customContextMenuRequested.connect(self._context_menu)
        self.refresh()

    def refresh(self) -> None:
        self._filling = True
        m = self.model
        headers = ["label", "x", "y", "z"] + [t.mesh.name for t in m.targets]
        self.setColumnCount(len(headers))
        self.setHorizontalHeaderLabels(headers)
        self.setRowCount(len(m.landmarks))
        for r, lm in enumerate(m.landmarks):
            item = QtWidgets.QTableWidgetItem(lm.label)
            c = label_color(lm.color)
            item.setData(QtCore.Qt.DecorationRole, QtGui.QColor.fromRgbF(float(c[0]), float(c[1]), float(c[2])))
            item.setData(QtCore.Qt.UserRole, lm.label)
            self.setItem(r, 0, item)
            for k in range(3):
                cell = QtWidgets.QTableWidgetItem(f"{lm.point.xyz[k]:.4g}")
                cell.setFlags(cell.flags() & ~QtCore.Qt.ItemIsEditable)
                self.setItem(r, 1 + k, cell)
            for j in range(len(m.targets)):
                self._set_conf_cell(r, j)
        self.resizeColumnsToContents()
        self._filling = False
        self._select_row(m.selected)

    def _set_conf_cell(self, row: int, j: int) -> None:
        m = self.model
        lm = m.landmarks[row]
        t = m.targets[j]
        res = t.results.get(lm.label)
        if res is None:
            text, tip = ("failed" if t.error else "…"), (t.error or "not transferred yet")
        elif res.diagnostics.get("chosen") == MISSING:
            text, tip = "missing", "marked missing on this target (Ctrl+Z to undo)"
        elif res.point is None:
            text, tip = "failed", res.status
        elif res.diagnostics.get("chosen") == "by hand":
            text, tip = "by hand", "placed by hand on this target (Ctrl+Z to undo)"
        elif res.diagnostics.get("chosen") == "checked":
            text, tip = "checked", "checked and kept in review (Ctrl+Z to undo)"
        elif res.diagnostics.get("shared_triangulation"):
            text, tip = "exact", "the source's triangulation: on the same face, at the same barycentric coordinates"
        else:
            chosen = res.diagnostics.get("chosen")
            text = f"{res.confidence:.2f}"
            tip = f"confidence {res.confidence:.3f}" + (f" ({chosen} alternative taken)" if chosen else "")
        cell = QtWidgets.QTableWidgetItem(text)
        cell.setToolTip(tip)
        cell.setFlags(cell.flags() & ~QtCore.Qt.ItemIsEditable)
        if res is not None and res.point is not None and res.confidence < 0.3:
            cell.setForeground(QtGui.QBrush(QtGui.QColor("#b00000")))
        self.setItem(row, 4 + j, cell)

    def cell_actions(self, row: int, column: int) -> list[tuple[str, object]]:
        """What the context menu of a cell offers, ``(text, do)``: on a target's cell, marking
        that landmark missing there (undoable), and going back to the engine's answer from any
        choice made there (missing, by hand, checked, an alternative)."""
        m = self.model
        j = column - 4
        if not (0 <= row < len(m.landmarks) and 0 <= j < len(m.targets)):
            return []
        label, t = m.landmarks[row].label, m.targets[j]
        res = t.results.get(label)
        actions = []
        if res is not None and res.diagnostics.get("chosen") != MISSING:
            actions.append((f"Mark {label} missing on {t.mesh.name}", lambda: m.mark_missing_on_target(j, label)))
        if label in t.accepted:
            actions.append((f"Use the engine's answer for {label} on {t.mesh.name}", lambda: m.drop_choice(j, label)))
        return actions

    def _context_menu(self, pos: QtCore.QPoint) -> None:
        index = self.indexAt(pos)
        actions = self.cell_actions(index.row(), index.column()) if index.isValid() else []
        if not actions:
            return
        menu = QtWidgets.QMenu(self)
        for text, do in actions:
            menu.addAction(text).triggered.connect(do)
        menu.exec(self.viewport().mapToGlobal(pos))

    def _refresh_target(self, j: int) -> None:
        if j >= self.columnCount() - 4:
            self.refresh()
            return
        self._filling = True
        for r in range(min(self.rowCount(), len(self.model.landmarks))):
            self._set_conf_cell(r, j)
        self._filling = False

    def _on_item_changed(self, item: QtWidgets.QTableWidgetItem) -> None:
        if self._filling or item.column() != 0:
            return
        old = item.data(QtCore.Qt.UserRole)
        if not self.model.rename_landmark(old, item.text()):
            self._filling = True
            item.setText(old)
            self._filling = False

    def _on_selection(self) -> None:
        if self._filling:
            return
        rows = {i.row() for i in self.selectedIndexes()}
        if rows:
            r = min(rows)
            if r < len(self.model.landmarks):
                self.model.select(self.model.landmarks[r].label)

    def _select_row(self, label: str) -> None:
        r = self.model.index_of(label) if label else -1
        self._filling = True
        if r >= 0:
            self.selectRow(r)
        else:
            self.clearSelection()
        self._filling = False
