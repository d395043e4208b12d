"""A dialog editing every engine parameter, generated from the ``Params`` dataclass."""

from __future__ import annotations

import dataclasses

from qtpy import QtWidgets

from ltmg_core import Params


class ParamsDialog(QtWidgets.QDialog):
    """Edit a copy of the parameters; ``params()`` returns the result, ``Restore defaults`` resets."""

    def __init__(self, params: Params, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Engine parameters")
        self._editors: dict[str, QtWidgets.QWidget] = {}
        form = QtWidgets.QFormLayout()
        docs = _field_docs()
        for f in dataclasses.fields(Params):
            value = getattr(params, f.name)
            editor = self._editor_for(f.name, value)
            editor.setToolTip(docs.get(f.name, ""))
            self._editors[f.name] = editor
            form.addRow(f.name.replace("_", " "), editor)
        inner = QtWidgets.QWidget()
        inner.setLayout(form)
        scroll = QtWidgets.QScrollArea()
        scroll.setWidget(inner)
        scroll.setWidgetResizable(True)
        buttons = QtWidgets.QDialogButtonBox(
            QtWidgets.QDialogButtonBox.Ok | QtWidgets.QDialogButtonBox.Cancel
            | QtWidgets.QDialogButtonBox.RestoreDefaults
        )
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        buttons.button(QtWidgets.QDialogButtonBox.RestoreDefaults).clicked.connect(self.restore_defaults)
        layout = QtWidgets.QVBoxLayout(self)
        layout.addWidget(QtWidgets.QLabel("Lengths are fractions of sqrt(surface area). Changing a parameter "
                                          "prepares every mesh again."))
        layout.addWidget(scroll)
        layout.addWidget(buttons)
        self.resize(520, 640)

    @staticmethod
    def _editor_for(name: str, value):
        if isinstance(value, bool):
            w = QtWidgets.QCheckBox()
            w.setChecked(value)
        elif name == "method":
            w = QtWidgets.QComboBox()
            w.addItems(["refined", "paper"])
            w.setCurrentText(value)
        elif isinstance(value, int):
            w = QtWidgets.QSpinBox()
            w.setRange(0, 10_000_000)
            w.setValue(value)
        elif isinstance(value, float):
            w = QtWidgets.QDoubleSpinBox()
            w.setDecimals(4)
            w.setRange(0.0, 1e6)
            w.setSingleStep(0.01)
            w.setValue(value)
        else:
            w = QtWidgets.QLineEdit(", ".join(str(v) for v in value))
        return w

    def set_values(self, params: Params) -> None:
        for name, w in self._editors.items():
            value = getattr(params, name)
            if isinstance(w, QtWidgets.QCheckBox):
                w.setChecked(value)
            elif isinstance(w, QtWidgets.QComboBox):
                w.setCurrentText(value)
            elif isinstance(w, QtWidgets.QLineEdit):
                w.setText(", ".join(str(v) for v in value))
            else:
                w.setValue(value)

    def restore_defaults(self) -> None:
        self.set_values(Params())

    def params(self) -> Params:
        values = {}
        for name, w in self._editors.items():
            if isinstance(w, QtWidgets.QCheckBox):
                values[name] = w.isChecked()
            elif isinstance(w, QtWidgets.QComboBox):
                values[name] = w.currentText()
            elif isinstance(w, QtWidgets.QLineEdit):
                default = getattr(Params(), name)
                kind = int if default and all(isinstance(v, int) for v in default) else float
                try:
                    values[name] = tuple(kind(float(t)) for t in w.text().replace(";", ",").split(",") if t.strip())
                except ValueError:
                    values[name] = getattr(Params(), name)
            else:
                values[name] = w.value()
        return Params(**values)


def _field_docs() -> dict[str, str]:
    """Attribute descriptions from the Params docstring (numpydoc 'Attributes' section)."""
    doc = Params.__doc__ or ""
    out, current = {}, None
    for line in doc.splitlines():
        s = line.strip()
        if " : " in s and not line.startswith(" " * 8):
            current = [n.strip() for n in s.split(" : ")[0].split(",")]  # "a, b : int" documents both
            for n in current:
                out[n] = ""
        elif current and s:
            for n in current:
                out[n] = (out[n] + " " + s).strip()
    return out
