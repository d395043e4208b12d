"""From files to the engine's inputs: meshes and source landmarks snapped to the surface."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from .errors import LandmarkFileError
from .geodesics import sqrt_area
from .landmarks_io import NamedPoint, read_landmarks
from .surface import ClosestPointFinder, SurfacePoint
from .transfer import Landmark

#: Landmarks farther than this fraction of sqrt(area) from the surface belong to another mesh.
MAX_SNAP_DISTANCE = 0.05


def snap_landmarks(V: np.ndarray, F: np.ndarray, points: Sequence[NamedPoint], name: str = "landmarks",
                   max_distance: float = MAX_SNAP_DISTANCE) -> list[Landmark]:
    """Snap named points to the closest surface point.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    points : sequence of NamedPoint
    name : str
        File name for messages.
    max_distance : float
        Largest accepted distance, relative to sqrt(area).

    Returns
    -------
    list of Landmark

    Raises
    ------
    LandmarkFileError
        When a point is farther than ``max_distance`` from the surface (a file for another mesh).
    """
    if not points:
        raise LandmarkFileError(f"{name}: no landmarks")
    finder = ClosestPointFinder(V, F)
    P = np.array([p.xyz for p in points], dtype=float)
    faces, bary, dist = finder.query(P)
    scale = sqrt_area(V, F)
    worst = int(np.argmax(dist))
    if dist[worst] > max_distance * scale:
        raise LandmarkFileError(
            f"{name}: landmark '{points[worst].label}' lies {dist[worst]:.4g} from the surface "
            f"({dist[worst] / scale:.0%} of the mesh size); is this file for another mesh?"
        )
    return [Landmark(p.label, SurfacePoint.on(V, F, f, b)) for p, f, b in zip(points, faces, bary, strict=True)]


def load_landmarks(path: str | os.PathLike, V: np.ndarray, F: np.ndarray, mesh: str | None = None) -> list[Landmark]:
    """Read a landmark file and snap its points to the mesh (V, F)."""
    return snap_landmarks(V, F, read_landmarks(path, mesh=mesh), os.path.basename(os.fspath(path)))
