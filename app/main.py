"""``ltmg-app [SOURCE [TARGET ...]]``: the desktop app; with no arguments it opens the bundled sample."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

SAMPLE = Path(__file__).resolve().parents[1] / "resources" / "sample"
SAMPLE_TARGETS = ("cat1.off", "cat10.off", "cat2.off")


def build_window(source: str | None, targets: list[str], landmarks: str | None, sample: bool,
                 autosave_path: str | None = None, restore_prompt: bool = True):
    """The main window with meshes (and landmarks) loaded; the sample when nothing is given."""
    from .window import MainWindow

    win = MainWindow(autosave_path=autosave_path, restore_prompt=restore_prompt and not (source or sample))
    if sample:
        source = str(SAMPLE / "cat0.off")
        targets = [str(SAMPLE / t) for t in SAMPLE_TARGETS]
        landmarks = str(SAMPLE / "cat0_landmarks.csv")
    if source and win.load_source(source):
        if landmarks:
            win.import_landmarks(landmarks)
        win.add_targets(targets)
    return win


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ltmg-app", description="Landmark transfer with minimal graph")
    parser.add_argument("source", nargs="?", help="source mesh (default: the bundled sample)")
    parser.add_argument("targets", nargs="*", help="target meshes")
    parser.add_argument("--landmarks", help="landmarks to place on the source (.csv, .fcsv, .mrk.json, .pp, .tps)")
    parser.add_argument("--screenshot", help="save a screenshot of the window once everything is transferred, "
                        "then quit (for headless checks)")
    args = parser.parse_args(argv)
    os.environ.setdefault("QT_API", "pyside6")
    from qtpy import QtCore, QtWidgets

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    app.setApplicationName("ltmg")
    app.setOrganizationName("ltmg")
    win = build_window(args.source, args.targets, args.landmarks, sample=args.source is None)
    win.show()
    if args.screenshot:
        def check():
            if win.worker.busy() or win._pending_jobs or win._paint_queue:  # (painted one view per turn)
                QtCore.QTimer.singleShot(200, check)
                return
            win.save_screenshot(args.screenshot)
            win.close()
        QtCore.QTimer.singleShot(500, check)
    return app.exec()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
