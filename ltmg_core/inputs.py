"""From files to the engine's inputs: meshes and source landmarks snapped to the surface."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from .errors import LandmarkFileError
from .geodesics import sqrt_area
from .landmarks_io import NamedPoint, read_landmarks
from .parts import MIN_PART_SHARE, MeshPart
from .surface import ClosestPointFinder, SurfacePoint
from .transfer import Landmark

#: Landmarks farther than this fraction of sqrt(area) from the surface belong to another mesh.
MAX_SNAP_DISTANCE = 0.05


def snap_landmarks(V: np.ndarray, F: np.ndarray, points: Sequence[NamedPoint], name: str = "landmarks",
                   max_distance: float = MAX_SNAP_DISTANCE,
                   dropped: tuple[np.ndarray, np.ndarray] | None = None,
                   parts: Sequence[MeshPart] | None = None) -> list[Landmark]:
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
    dropped : (V', F'), optional
        The parts of the mesh as given that cleaning dropped (its smaller connected components,
        :attr:`~ltmg_core.mesh.CleanReport.dropped_parts`): a point on them is refused as such.
    parts : sequence of MeshPart, optional
        The mesh's other parts that landmarks may lie on (:func:`~ltmg_core.parts.other_parts`):
        a point closer to one of these than to the largest part is snapped to it
        (``Landmark.part``). Without them, every point is snapped to the largest part.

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
    P = np.array([p.xyz for p in points], dtype=float)
    meshes = {0: (V, F), **{p.rank: (p.V, p.F) for p in parts or ()}}
    # Each point on the closest of the parts (a tooth's landmark may lie nearer the jaw's part
    # than the skull's, though near both).
    faces, bary, dist = (np.stack(a) for a in zip(*(ClosestPointFinder(*mesh).query(P) for mesh in meshes.values()),
                                                 strict=True))
    nearest, rows = np.argmin(dist, axis=0), np.arange(len(P))
    faces, bary, dist = faces[nearest, rows], bary[nearest, rows], dist[nearest, rows]
    part = np.array(list(meshes))[nearest]
    scale = sqrt_area(V, F)
    worst = int(np.argmax(dist))
    if dist[worst] > max_distance * scale and dropped is not None:
        far = np.flatnonzero(dist > max_distance * scale)
        apart = far[ClosestPointFinder(*dropped).query(P[far])[2] <= max_distance * scale]
        if len(apart):
            labels = ", ".join(f"'{points[i].label}'" for i in apart[:5]) + (", ..." if len(apart) > 5 else "")
            one = len(apart) == 1
            where = (f"{'lies' if one else 'lie'} on a separate part of the mesh, not on its largest connected "
                     "part, the only one used here (the command line, ltmg transfer, transfers landmarks on "
                     f"other parts of at least {MIN_PART_SHARE:.0%} of the area, part by part)") if parts is None else (
                     f"{'lies' if one else 'lie'} on a separate part of the mesh smaller than "
                     f"{MIN_PART_SHARE:.0%} of its area (debris, not transferred)")
            raise LandmarkFileError(f"{name}: {'landmark' if one else f'{len(apart)} landmarks'} {labels} {where}")
    if dist[worst] > max_distance * scale:
        raise LandmarkFileError(
            f"{name}: landmark '{points[worst].label}' lies {dist[worst]:.4g} from the surface "
            f"({dist[worst] / scale:.0%} of the mesh size); is this file for another mesh?"
        )
    return [Landmark(p.label, SurfacePoint.on(*meshes[int(k)], f, b), int(k))
            for p, f, b, k in zip(points, faces, bary, part, strict=True)]


def load_landmarks(path: str | os.PathLike, V: np.ndarray, F: np.ndarray, mesh: str | None = None,
                   dropped: tuple[np.ndarray, np.ndarray] | None = None,
                   parts: Sequence[MeshPart] | None = None) -> list[Landmark]:
    """Read a landmark file and snap its points to the mesh (V, F) (see :func:`snap_landmarks`)."""
    return snap_landmarks(V, F, read_landmarks(path, mesh=mesh), os.path.basename(os.fspath(path)),
                          dropped=dropped, parts=parts)
