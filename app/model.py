"""The session model: meshes, landmarks, results and parameters, with undo.

It is the single source of truth the views observe. Every change of the landmarks goes through a
``QUndoCommand`` on :attr:`SessionModel.undo_stack`, so add, move, rename, delete and import can be
undone and redone; each landmark carries a version number that grows with every change, so a
result computed for an older version is recognized as stale and dropped.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace

import numpy as np
from qtpy import QtCore, QtGui

from ltmg_core import Params
from ltmg_core.confidence import REVIEW_SHARE, review_count
from ltmg_core.landmarks_io import atomic_write_text
from ltmg_core.parts import PartNumbering
from ltmg_core.surface import SurfacePoint
from ltmg_core.transfer import LandmarkResult

from .jobs import frozen

SESSION_VERSION = 1
#: ``diagnostics["chosen"]`` of a landmark the user marked missing on a target.
MISSING = "missing"


def missing_result(label: str) -> LandmarkResult:
    """The answer of a landmark the user marked missing on a target: no position."""
    return LandmarkResult(label, None, 0.0, status="marked missing on this target", diagnostics={"chosen": MISSING})


@dataclass(frozen=True)
class MeshEntry:
    """A loaded mesh (arrays are read-only)."""

    key: str
    path: str
    V: np.ndarray
    F: np.ndarray
    warnings: tuple[str, ...] = ()
    #: The smaller connected components left out when it was read (``CleanReport.dropped_parts``).
    dropped: tuple[np.ndarray, np.ndarray] | None = field(default=None, compare=False, repr=False)
    #: Those of them that are parts, not debris (:func:`ltmg_core.parts.other_parts`), numbered
    #: after the largest part as one mesh: :attr:`whole_V`, :attr:`whole_F`. Landmarks and answers
    #: are points of that whole mesh (the engine works on ``V``, ``F``, the largest part).
    numbering: PartNumbering | None = field(default=None, compare=False, repr=False)
    whole_V: np.ndarray | None = field(default=None, compare=False, repr=False)
    whole_F: np.ndarray | None = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        if self.numbering is None:
            object.__setattr__(self, "numbering", PartNumbering(len(self.V), len(self.F)))
        if self.whole_V is None:
            V, F = self.numbering.whole(np.asarray(self.V), np.asarray(self.F))
            object.__setattr__(self, "whole_V", frozen(V) if self.numbering.parts else self.V)
            object.__setattr__(self, "whole_F", frozen(F) if self.numbering.parts else self.F)

    @property
    def name(self) -> str:
        return os.path.basename(self.path)


@dataclass(frozen=True)
class LandmarkState:
    """A landmark on the source."""

    label: str
    point: SurfacePoint
    color: int
    version: int = 0


@dataclass
class TargetState:
    """What is known about one target."""

    mesh: MeshEntry
    prepared: bool = False
    ready: bool = False  # matched to the source and refined: a new landmark is only a localization
    error: str | None = None
    progress: float = 0.0
    results: dict[str, LandmarkResult] = field(default_factory=dict)
    versions: dict[str, int] = field(default_factory=dict)
    feature_vertices: np.ndarray | None = None
    # Alternatives the user accepted: label -> (landmark version, result). They win over what the
    # engine computes for the same version of the landmark; moving the landmark drops them.
    accepted: dict[str, tuple[int, LandmarkResult]] = field(default_factory=dict)
    route: str | None = None  # key of the target it is reached through (ltmg_core.family), if any
    opinions: tuple[str, ...] = ()  # keys of the targets whose answers compete with the direct ones
    map_distortion: float = float("nan")  # of the map behind the latest results
    repaired_share: float = 0.0  # of that map's samples in a part put back (mirrored, or on another part)
    descriptor_start: bool = False  # that map started from the wave kernel signature (too few feature points)


class SessionModel(QtCore.QObject):
    """Landmarks, meshes, results and parameters; observers connect to the signals."""

    landmarks_changed = QtCore.Signal()
    selection_changed = QtCore.Signal(str)
    meshes_changed = QtCore.Signal()
    target_changed = QtCore.Signal(int)
    params_changed = QtCore.Signal()
    landmarks_edited = QtCore.Signal(object)  # tuple of labels whose position changed (added/moved)
    answers_dropped = QtCore.Signal(int)      # a target whose answers of some landmarks are to be computed again

    def __init__(self, parent=None):
        super().__init__(parent)
        self.source: MeshEntry | None = None
        self.source_prepared = False
        self.source_error: str | None = None
        self.source_features: np.ndarray | None = None
        self.targets: list[TargetState] = []
        self.landmarks: list[LandmarkState] = []
        self.selected: str = ""
        self.params = Params()
        self.undo_stack = QtGui.QUndoStack(self)
        self._next_color = 0
        self._version = 0

    # -- queries ---------------------------------------------------------------------------

    def labels(self) -> list[str]:
        return [lm.label for lm in self.landmarks]

    def landmark(self, label: str) -> LandmarkState | None:
        return next((lm for lm in self.landmarks if lm.label == label), None)

    def index_of(self, label: str) -> int:
        return next((i for i, lm in enumerate(self.landmarks) if lm.label == label), -1)

    def review_queue(self, share: float = REVIEW_SHARE) -> list[tuple[int, str, float]]:
        """The answers to look at first: of the current answers on all targets, the least
        confident ``share`` (at least one when there is any), least confident first, without
        those the user has reviewed since (placed by hand, taken among the alternatives or kept
        as checked: they count with the engine's confidence, so the set does not grow as it is
        worked through).

        Exact answers (a target with the source's triangulation) and those computed for an older
        position of their landmark are not counted.

        Returns
        -------
        list of (target index, label, confidence)
        """
        current = {lm.label: lm.version for lm in self.landmarks}
        order = {lm.label: k for k, lm in enumerate(self.landmarks)}
        answers = []
        for i, t in enumerate(self.targets):
            for label, res in t.results.items():
                if label not in current or t.versions.get(label) != current[label]:
                    continue
                if res.point is None and res.diagnostics.get("chosen") != MISSING:
                    continue
                if res.diagnostics.get("shared_triangulation"):
                    continue
                if not res.diagnostics.get("chosen"):
                    answers.append((res.confidence, i, order[label], label, False))
                elif res.diagnostics.get("engine_confidence") is not None:
                    answers.append((float(res.diagnostics["engine_confidence"]), i, order[label], label, True))
        answers.sort()
        count = review_count(len(answers), share)
        return [(i, label, conf) for conf, i, _, label, reviewed in answers[:count] if not reviewed]

    def next_free_label(self) -> str:
        used = set(self.labels())
        k = 1
        while f"L{k}" in used:
            k += 1
        return f"L{k}"

    # -- landmark edits (undoable) ---------------------------------------------------------

    def add_landmark(self, point: SurfacePoint, label: str | None = None) -> str:
        label = label or self.next_free_label()
        state = LandmarkState(label, point, self._take_color())
        self.undo_stack.push(_AddCommand(self, state, len(self.landmarks)))
        return label

    def move_landmark(self, label: str, point: SurfacePoint) -> None:
        old = self.landmark(label)
        if old is not None:
            self.undo_stack.push(_MoveCommand(self, label, old.point, point))

    def rename_landmark(self, label: str, new: str) -> bool:
        new = new.strip()
        if not new or new == label or new in self.labels() or self.landmark(label) is None:
            return False
        self.undo_stack.push(_RenameCommand(self, label, new))
        return True

    def delete_landmark(self, label: str) -> None:
        i = self.index_of(label)
        if i >= 0:
            self.undo_stack.push(_DeleteCommand(self, self.landmarks[i], i))

    def replace_landmarks(self, points: list[tuple[str, SurfacePoint]], text: str = "Import landmarks") -> None:
        """Replace every landmark at once (one undo step)."""
        self.undo_stack.beginMacro(text)
        for lm in list(reversed(self.landmarks)):
            self.delete_landmark(lm.label)
        for label, point in points:
            self.add_landmark(point, label)
        self.undo_stack.endMacro()

    def select(self, label: str) -> None:
        if label != self.selected:
            self.selected = label
            self.selection_changed.emit(label)

    # -- raw mutations, used by the undo commands only ------------------------------------

    def _take_color(self) -> int:
        c = self._next_color
        self._next_color += 1
        return c

    def _bump(self, state: LandmarkState) -> LandmarkState:
        self._version += 1
        return replace(state, version=self._version)

    def _insert(self, state: LandmarkState, index: int) -> None:
        state = self._bump(state)
        self.landmarks.insert(index, state)
        self.landmarks_changed.emit()
        self.landmarks_edited.emit((state.label,))

    def _remove(self, label: str) -> None:
        i = self.index_of(label)
        if i < 0:
            return
        del self.landmarks[i]
        for t in self.targets:
            t.results.pop(label, None)
            t.versions.pop(label, None)
        if self.selected == label:
            self.select("")
        self.landmarks_changed.emit()

    def _set_point(self, label: str, point: SurfacePoint) -> None:
        i = self.index_of(label)
        if i < 0:
            return
        self.landmarks[i] = self._bump(replace(self.landmarks[i], point=point))
        self.landmarks_changed.emit()
        self.landmarks_edited.emit((label,))

    def _rename(self, old: str, new: str) -> None:
        i = self.index_of(old)
        if i < 0:
            return
        self.landmarks[i] = replace(self.landmarks[i], label=new)
        for t in self.targets:
            if old in t.results:
                res = t.results.pop(old)
                t.results[new] = replace(res, label=new)
            if old in t.accepted:
                version, res = t.accepted.pop(old)
                t.accepted[new] = (version, replace(res, label=new))
            if old in t.versions:
                t.versions[new] = t.versions.pop(old)
        if self.selected == old:
            self.selected = new
        self.landmarks_changed.emit()

    # -- meshes, results, parameters ------------------------------------------------------

    def set_source(self, mesh: MeshEntry) -> None:
        self.source = mesh
        self.source_prepared = False
        self.source_error = None
        self.source_features = None
        self.landmarks = []
        self.undo_stack.clear()
        for t in self.targets:
            t.ready = False
            t.results.clear()
            t.versions.clear()
            t.accepted.clear()
            t.route, t.opinions = None, ()
        self.select("")
        self.meshes_changed.emit()
        self.landmarks_changed.emit()

    def add_target(self, mesh: MeshEntry) -> int:
        self.targets.append(TargetState(mesh))
        self.meshes_changed.emit()
        return len(self.targets) - 1

    def remove_target(self, index: int) -> None:
        del self.targets[index]
        self.meshes_changed.emit()

    def target_index(self, key: str) -> int:
        return next((i for i, t in enumerate(self.targets) if t.mesh.key == key), -1)

    def set_target_results(self, index: int, batch: list[tuple[int, LandmarkResult]], error: str | None,
                           map_distortion: float = float("nan"), repaired_share: float = 0.0,
                           descriptor_start: bool = False) -> None:
        """Store results, dropping those computed for a landmark version that is no longer current."""
        t = self.targets[index]
        t.error = error
        t.map_distortion, t.repaired_share, t.descriptor_start = map_distortion, repaired_share, descriptor_start
        t.ready = True
        self.set_part_results(index, batch)

    def set_part_results(self, index: int, batch: list[tuple[int, LandmarkResult]]) -> None:
        """Store results of landmarks on the meshes' other parts (or any results) without
        touching what is known of the target's own map; those of an old landmark version are
        dropped."""
        t = self.targets[index]
        current = {lm.label: lm.version for lm in self.landmarks}
        for version, res in batch:
            if current.get(res.label) == version:
                chosen = t.accepted.get(res.label)
                t.results[res.label] = chosen[1] if chosen and chosen[0] == version else res
                t.versions[res.label] = version
        self.target_changed.emit(index)

    def _answer_on(self, index: int, label: str) -> tuple[TargetState | None, LandmarkResult | None,
                                                          LandmarkState | None]:
        """Target ``index`` (None when out of range), its answer for ``label`` and that landmark."""
        t = self.targets[index] if 0 <= index < len(self.targets) else None
        return t, (t.results.get(label) if t else None), self.landmark(label)

    def accept_alternative(self, index: int, label: str, k: int) -> bool:
        """Take alternative ``k`` of ``label`` on target ``index`` as its answer (undoable)."""
        _, res, lm = self._answer_on(index, label)
        if res is None or lm is None or not 0 <= k < len(res.alternatives):
            return False
        self.undo_stack.push(_AcceptCommand(self, index, label, lm.version, res, res.with_alternative(k)))
        return True

    def place_on_target(self, index: int, label: str, point: SurfacePoint) -> bool:
        """The user puts ``label`` at ``point`` on target ``index`` by hand (undoable): it wins
        over the engine's answer, with confidence 1 and no alternatives, until the landmark moves
        on the source."""
        t, res, lm = self._answer_on(index, label)
        if res is None or lm is None:
            return False
        placed = LandmarkResult(label, point, 1.0, diagnostics={"chosen": "by hand"})
        self.undo_stack.push(_AcceptCommand(self, index, label, lm.version, res, placed,
                                            f"Place {label} on {t.mesh.name} by hand"))
        return True

    def confirm_on_target(self, index: int, label: str) -> bool:
        """The user checked the engine's answer for ``label`` on target ``index`` and keeps it
        (undoable): confidence 1, marked "checked", kept until the landmark moves on the source."""
        t, res, lm = self._answer_on(index, label)
        if res is None or res.point is None or lm is None:
            return False
        checked = LandmarkResult(label, res.point, 1.0, diagnostics={"chosen": "checked"})
        self.undo_stack.push(_AcceptCommand(self, index, label, lm.version, res, checked,
                                            f"Confirm {label} on {t.mesh.name}"))
        return True

    def mark_missing_on_target(self, index: int, label: str) -> bool:
        """The user says ``label`` is not on target ``index`` (a damaged specimen, a part it lacks;
        undoable): no position there, exported as missing (NA in the .tps and Morphologika files,
        no row in the CSV), kept until the landmark moves on the source."""
        t, res, lm = self._answer_on(index, label)
        if res is None or lm is None or res.diagnostics.get("chosen") == MISSING:
            return False
        missing = missing_result(label)
        self.undo_stack.push(_AcceptCommand(self, index, label, lm.version, res, missing,
                                            f"Mark {label} missing on {t.mesh.name}"))
        return True

    def drop_choice(self, index: int, label: str) -> bool:
        """Forget the user's choice for ``label`` on target ``index`` (missing, by hand, checked or
        an alternative): its answer is the engine's again, asked for anew (:attr:`answers_dropped`).
        Not an undo step (the engine's answer comes later); the choice can be made again."""
        t, _, _ = self._answer_on(index, label)
        if t is None or label not in t.accepted:
            return False
        del t.accepted[label]
        t.results.pop(label, None)
        t.versions.pop(label, None)
        self.target_changed.emit(index)
        self.answers_dropped.emit(index)
        return True

    def _apply_choice(self, index: int, label: str, version: int, result: LandmarkResult,
                      accepted: tuple[int, LandmarkResult] | None) -> None:
        t = self.targets[index]
        lm = self.landmark(label)
        if lm is None or lm.version != version:
            return  # the landmark changed since: the choice no longer applies
        t.results[label] = result
        if accepted is None:
            t.accepted.pop(label, None)
        else:
            t.accepted[label] = accepted
        self.target_changed.emit(index)

    def set_params(self, params: Params) -> None:
        if params != self.params:
            self.params = params
            self.source_prepared = False
            for t in self.targets:
                t.prepared = t.ready = False
                t.results.clear()
                t.versions.clear()
                t.error = None
                t.route, t.opinions = None, ()
                t.map_distortion, t.repaired_share, t.descriptor_start = float("nan"), 0.0, False
            self.params_changed.emit()

    def stale_labels(self, index: int) -> tuple[str, ...]:
        """Landmarks whose result on target ``index`` is missing or out of date."""
        t = self.targets[index]
        return tuple(lm.label for lm in self.landmarks if t.versions.get(lm.label) != lm.version)

    # -- sessions ---------------------------------------------------------------------------

    def to_json(self) -> dict:
        return {
            "ltmg_session": SESSION_VERSION,
            "source": self.source.path if self.source else None,
            "targets": [t.mesh.path for t in self.targets],
            "landmarks": [
                {"label": lm.label, "face": lm.point.face, "bary": [float(b) for b in lm.point.bary],
                 "xyz": [float(c) for c in lm.point.xyz]}
                for lm in self.landmarks
            ],
            "params": self.params.to_dict(),
            "choices": self._choices_json(),
        }

    def _choices_json(self) -> list[dict]:
        """Positions the user chose on targets (alternatives taken, landmarks placed by hand)."""
        current = {lm.label: lm.version for lm in self.landmarks}
        out = []
        for t in self.targets:
            for label, (version, res) in t.accepted.items():
                if current.get(label) == version and res.diagnostics.get("chosen") == MISSING:
                    out.append({"target": t.mesh.path, "label": label, "kind": MISSING,
                                "engine_confidence": res.diagnostics.get("engine_confidence")})
                elif current.get(label) == version and res.point is not None:
                    out.append({"target": t.mesh.path, "label": label, "face": res.point.face,
                                "bary": [float(b) for b in res.point.bary], "confidence": float(res.confidence),
                                "kind": str(res.diagnostics.get("chosen", "by hand")),
                                "engine_confidence": res.diagnostics.get("engine_confidence")})
        return out

    def restore_choices(self, entries: list) -> int:
        """Put back the choices of a saved session (:meth:`_choices_json`) on the targets and
        landmarks now open; entries that no longer fit are skipped. Returns how many were kept."""
        kept = 0
        for e in entries if isinstance(entries, list) else []:
            try:
                i = next(k for k, t in enumerate(self.targets) if t.mesh.path == os.path.abspath(str(e["target"])))
                t, lm = self.targets[i], self.landmark(str(e["label"]))
                if lm is None:
                    continue
                diagnostics = {"chosen": str(e.get("kind", "by hand"))}
                if e.get("engine_confidence") is not None:
                    diagnostics["engine_confidence"] = float(e["engine_confidence"])
                if diagnostics["chosen"] == MISSING:
                    res = replace(missing_result(lm.label), diagnostics=diagnostics)
                else:
                    face, bary = int(e["face"]), np.asarray(e["bary"], dtype=float)
                    if not 0 <= face < len(t.mesh.whole_F) or bary.shape != (3,) or not np.all(np.isfinite(bary)):
                        continue
                    point = SurfacePoint.on(t.mesh.whole_V, t.mesh.whole_F, face, bary)
                    res = LandmarkResult(lm.label, point, float(np.clip(float(e.get("confidence", 1.0)), 0.0, 1.0)),
                                         diagnostics=diagnostics)
            except (StopIteration, KeyError, ValueError, TypeError):
                continue
            t.accepted[lm.label] = (lm.version, res)
            t.results[lm.label] = res
            kept += 1
            self.target_changed.emit(i)
        return kept

    def save(self, path: str) -> None:
        atomic_write_text(path, json.dumps(self.to_json(), indent=2) + "\n")


def read_session(path: str) -> dict:
    """Load and check a session file; raises ValueError with a message for a bad one."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{os.path.basename(path)}: not a readable session ({exc.__class__.__name__})") from None
    if not isinstance(data, dict) or data.get("ltmg_session") != SESSION_VERSION:
        raise ValueError(f"{os.path.basename(path)}: not an ltmg session file")
    if not isinstance(data.get("targets", []), list) or not isinstance(data.get("landmarks", []), list):
        raise ValueError(f"{os.path.basename(path)}: malformed session")
    return data


class _AddCommand(QtGui.QUndoCommand):
    def __init__(self, model: SessionModel, state: LandmarkState, index: int):
        super().__init__(f"Add {state.label}")
        self.model, self.state, self.index = model, state, index

    def redo(self):
        self.model._insert(self.state, self.index)

    def undo(self):
        self.model._remove(self.state.label)


class _DeleteCommand(QtGui.QUndoCommand):
    def __init__(self, model: SessionModel, state: LandmarkState, index: int):
        super().__init__(f"Delete {state.label}")
        self.model, self.state, self.index = model, state, index

    def redo(self):
        self.model._remove(self.state.label)

    def undo(self):
        self.model._insert(self.state, self.index)


class _MoveCommand(QtGui.QUndoCommand):
    def __init__(self, model: SessionModel, label: str, old: SurfacePoint, new: SurfacePoint):
        super().__init__(f"Move {label}")
        self.model, self.label, self.old, self.new = model, label, old, new

    def redo(self):
        self.model._set_point(self.label, self.new)

    def undo(self):
        self.model._set_point(self.label, self.old)


class _AcceptCommand(QtGui.QUndoCommand):
    def __init__(self, model: SessionModel, index: int, label: str, version: int,
                 old: LandmarkResult, new: LandmarkResult, text: str | None = None):
        super().__init__(text or f"Accept alternative of {label} on {model.targets[index].mesh.name}")
        # The engine's confidence goes with the user's choice: what the review queue ranks it by.
        engine = float(old.diagnostics.get("engine_confidence", old.confidence))
        new = replace(new, diagnostics={**new.diagnostics, "engine_confidence": engine})
        self.model, self.index, self.label, self.version, self.old, self.new = model, index, label, version, old, new
        self.target_key = model.targets[index].mesh.key
        self.was_accepted = model.targets[index].accepted.get(label)

    def _index(self) -> int:
        return self.model.target_index(self.target_key)

    def redo(self):
        if (i := self._index()) >= 0:
            self.model._apply_choice(i, self.label, self.version, self.new, (self.version, self.new))

    def undo(self):
        if (i := self._index()) >= 0:
            self.model._apply_choice(i, self.label, self.version, self.old, self.was_accepted)


class _RenameCommand(QtGui.QUndoCommand):
    def __init__(self, model: SessionModel, old: str, new: str):
        super().__init__(f"Rename {old} to {new}")
        self.model, self.old, self.new = model, old, new

    def redo(self):
        self.model._rename(self.old, self.new)

    def undo(self):
        self.model._rename(self.new, self.old)
