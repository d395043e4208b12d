"""Targets that share the source's triangulation (beyond the paper).

Frames of one animation, the poses of a rig, a performance captured by deforming one template,
specimens registered to one template (as geometric morphometrics pipelines produce them): their
meshes have the same vertices, in the same order, joined by the same faces. There the
correspondence is given by the meshes themselves: a landmark lies on the same face at the same
barycentric coordinates in every frame. That answer is exact, which no geometric transfer is
(the engine places 92-99% of the landmarks of the Sumner pose families within 0.05 sqrt(area)),
and it costs nothing, so it is what a user of such a family expects from the tool.

The test is on the cleaned meshes (:func:`~ltmg_core.mesh.clean_mesh`): if cleaning a frame
changed its triangulation (a face degenerate in one pose, vertices welded where they touch), the
triangulations differ and the target is transferred geometrically. ``Params.shared_triangulation``
turns this off; ``ltmg evaluate`` and the benchmarks always measure the geometric engine.
"""

from __future__ import annotations

import numpy as np

from .surface import SurfacePoint


def same_triangulation(V_source: np.ndarray, F_source: np.ndarray, V_target: np.ndarray, F_target: np.ndarray) -> bool:
    """Whether two meshes have the same vertex count and the same faces, in the same order.

    Parameters
    ----------
    V_source : (n, 3) float
    F_source : (m, 3) int
    V_target : (n', 3) float
    F_target : (m', 3) int

    Returns
    -------
    bool
    """
    return (
        len(V_source) == len(V_target)
        and np.shape(F_source) == np.shape(F_target)
        and bool(np.array_equal(np.asarray(F_source), np.asarray(F_target)))
    )


def carry_point(point: SurfacePoint, V_target: np.ndarray, F_target: np.ndarray) -> SurfacePoint:
    """The point on the same face at the same barycentric coordinates of a mesh with the same
    triangulation.

    Parameters
    ----------
    point : SurfacePoint
    V_target : (n, 3) float
    F_target : (m, 3) int

    Returns
    -------
    SurfacePoint
    """
    bary = np.asarray(point.bary, dtype=float)
    return SurfacePoint(face=int(point.face), bary=bary, xyz=bary @ np.asarray(V_target)[F_target[int(point.face)]])
