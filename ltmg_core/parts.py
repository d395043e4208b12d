"""The other parts of a mesh: landmarks on them transferred part by part (beyond the paper).

Cleaning keeps a mesh's largest connected part for the engine (:func:`~ltmg_core.mesh.clean_mesh`),
but a specimen may come in several: a skull with its mandible, a character with its eyes and
teeth. A landmark on another part is transferred on that part alone, as a mesh of its own, to the
target's corresponding part:

* a target part with the same triangulation at the same place in the file (the frames of one
  rig): carried on its faces;
* otherwise the target's part of the same rank by area (if no other part took it), when its
  share of its mesh's area is close to the source part's (within :data:`SHARE_RATIO`):
  transferred geometrically by the whole engine (if both have :data:`MIN_PART_VERTICES`). Two
  parts of nearly the same size (a pair of ears) cannot be told apart by size, so landmarks on
  them are transferred but flagged (:func:`ambiguous_ranks`).

Parts below :data:`MIN_PART_SHARE` of the whole area are scan debris and stay ignored.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np

from .errors import TransferError
from .mesh import clean_mesh, face_areas, face_components, submesh
from .shared_mesh import same_triangulation
from .surface import SurfacePoint

#: Parts smaller than this share of the whole surface are debris, not parts.
MIN_PART_SHARE = 0.01
#: Largest ratio between two parts' shares of their meshes' areas for them to correspond.
SHARE_RATIO = 1.5
#: Two parts of one mesh whose areas differ by less than this fraction cannot be told apart by size.
SIZE_TIE = 0.1
#: Fewest vertices of a part transferred geometrically (a few triangles have no shape to match).
MIN_PART_VERTICES = 100


@dataclass(frozen=True)
class MeshPart:
    """One connected part of a mesh other than its largest.

    Attributes
    ----------
    rank : int
        1 for the largest of the other parts, 2 for the next, ...
    V : (n, 3) float
    F : (m, 3) int
        The part cleaned on its own (one component, consistently oriented).
    share : float
        Its share of the whole mesh's area (largest part included).
    first_face : int
        Its first face's place among the other parts' faces, in the file's order: two frames of
        one rig have each part at the same place (a pair of eyes has one triangulation).
    """

    rank: int
    V: np.ndarray
    F: np.ndarray
    share: float
    first_face: int


def other_parts(main: tuple[np.ndarray, np.ndarray], dropped: tuple[np.ndarray, np.ndarray] | None,
                min_share: float = MIN_PART_SHARE) -> list[MeshPart]:
    """A mesh's parts other than its largest, largest first.

    Parameters
    ----------
    main : (V, F)
        The largest part, as cleaning kept it.
    dropped : (V', F') or None
        The other parts in one mesh (:attr:`~ltmg_core.mesh.CleanReport.dropped_parts`).
    min_share : float
        Smaller parts (share of the whole area) are left out.

    Returns
    -------
    list of MeshPart
    """
    if dropped is None or len(dropped[1]) == 0:
        return []
    Vd, Fd = np.asarray(dropped[0], dtype=float), np.asarray(dropped[1], dtype=np.int64)
    labels = face_components(Fd, len(Vd))
    areas = np.bincount(labels, weights=face_areas(Vd, Fd))
    total = float(face_areas(*main).sum() + areas.sum())
    parts = []
    for label in np.argsort(-areas, kind="stable"):
        if areas[label] < min_share * total:
            break
        faces = np.flatnonzero(labels == label)
        V, F, _ = clean_mesh(*submesh(Vd, Fd[faces]))
        parts.append(MeshPart(len(parts) + 1, V, F, float(areas[label] / total), int(faces[0])))
    return parts


def parts_mesh(parts: list[MeshPart]) -> tuple[np.ndarray, np.ndarray] | None:
    """The parts as one mesh (to be shown), or None when there are none.

    Parameters
    ----------
    parts : list of MeshPart

    Returns
    -------
    V : (n, 3) float
    F : (m, 3) int
    """
    if not parts:
        return None
    offsets = np.cumsum([0] + [len(p.V) for p in parts[:-1]])
    return np.vstack([p.V for p in parts]), np.vstack([p.F + o for p, o in zip(parts, offsets, strict=True)])


def corresponding_parts(parts: list[MeshPart], candidates: list[MeshPart], shared_triangulation: bool = True
                        ) -> dict[int, tuple[MeshPart, bool]]:
    """The target's part that corresponds to each source part (module docstring), each target
    part given to one source part at most.

    Parameters
    ----------
    parts : list of MeshPart
        On the source.
    candidates : list of MeshPart
        The target's other parts (:func:`other_parts`).
    shared_triangulation : bool
        First pair the parts with the same triangulation at the same place in the file
        (``Params.shared_triangulation``).

    Returns
    -------
    dict of int to (MeshPart, bool)
        Source part rank -> its target part, and whether that has the source part's
        triangulation (carried); source parts without one are left out.
    """
    out: dict[int, tuple[MeshPart, bool]] = {}
    taken: set[int] = set()
    if shared_triangulation:
        for part in parts:
            for c in candidates:
                if c.rank not in taken and c.first_face == part.first_face and same_triangulation(
                        part.V, part.F, c.V, c.F):
                    out[part.rank] = (c, True)
                    taken.add(c.rank)
                    break
    by_rank = {c.rank: c for c in candidates}
    for part in parts:
        c = by_rank.get(part.rank)
        if part.rank in out or c is None or c.rank in taken:
            continue
        if max(c.share / part.share, part.share / c.share) <= SHARE_RATIO:
            out[part.rank] = (c, False)
            taken.add(c.rank)
    return out


def part_place(part: MeshPart) -> str:
    """How messages name a source part: "the source's part 1 (20% of the mesh's area)"."""
    return f"the source's part {part.rank} ({100 * part.share:.0f}% of the mesh's area)"


def no_corresponding_part(part: MeshPart) -> str:
    """The status of a landmark on source ``part`` on a target without a corresponding part."""
    return f"no part of this mesh corresponds to {part_place(part)}"


def check_transferable(part: MeshPart, target_part: MeshPart) -> None:
    """Raise :class:`~ltmg_core.errors.TransferError` when either part is too coarse to be
    transferred geometrically (:data:`MIN_PART_VERTICES`)."""
    if min(len(part.V), len(target_part.V)) < MIN_PART_VERTICES:
        raise TransferError(f"it or this mesh's part has fewer than {MIN_PART_VERTICES} vertices: too coarse to "
                            "transfer")


def part_status(status: str, part: MeshPart) -> str:
    """A landmark's status on source ``part``: a failure says which part it was on."""
    return status if status == "ok" else f"on {part_place(part)}: {status}"


def ambiguous_ranks(parts: list[MeshPart]) -> set[int]:
    """Ranks of the parts whose size is within :data:`SIZE_TIE` of another part's (which one is
    which then cannot be told by size)."""
    out = set()
    for a, b in itertools.pairwise(parts):
        if b.share > (1.0 - SIZE_TIE) * a.share:
            out.update((a.rank, b.rank))
    return out


@dataclass(frozen=True)
class PartNumbering:
    """A mesh's largest part and its other parts numbered as one mesh: the largest part's
    vertices and faces first, then each other part's, by rank (as the app shows and picks them).

    Attributes
    ----------
    n_vertices, n_faces : int
        The largest part's.
    parts : tuple of MeshPart
        The other parts, by rank (:func:`other_parts`).
    """

    n_vertices: int
    n_faces: int
    parts: tuple[MeshPart, ...] = ()

    @property
    def vertex_starts(self) -> np.ndarray:
        """(k + 1,) int: where each part's vertices start (the largest part's first)."""
        return np.cumsum([0, self.n_vertices] + [len(p.V) for p in self.parts])[:-1]

    @property
    def face_starts(self) -> np.ndarray:
        """(k + 1,) int: where each part's faces start (the largest part's first)."""
        return np.cumsum([0, self.n_faces] + [len(p.F) for p in self.parts])[:-1]

    def whole(self, V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The whole mesh in this numbering.

        Parameters
        ----------
        V : (n, 3) float
        F : (m, 3) int
            The largest part.

        Returns
        -------
        V : (n', 3) float
        F : (m', 3) int
        """
        if not self.parts:
            return V, F
        others = parts_mesh(list(self.parts))
        return np.vstack([V, others[0]]), np.vstack([F, others[1] + len(V)])

    def part_of(self, face: int) -> int:
        """The rank of the part a face of the whole mesh lies on (0: the largest)."""
        return int(np.searchsorted(self.face_starts, int(face), side="right")) - 1

    def to_part(self, point: SurfacePoint) -> tuple[int, SurfacePoint]:
        """A point of the whole mesh as (rank, the same point in its part's own numbering)."""
        rank = self.part_of(point.face)
        return rank, replace(point, face=int(point.face - self.face_starts[rank]))

    def from_part(self, rank: int, point: SurfacePoint) -> SurfacePoint:
        """A point in part ``rank``'s own numbering as a point of the whole mesh."""
        return replace(point, face=int(point.face + self.face_starts[rank]))


def result_from_parts(result, source: PartNumbering, source_rank: int, target: PartNumbering, target_rank: int):
    """A landmark's result computed between two parts, in the whole meshes' numbering: its
    answer and alternatives on the target, its graph's vertices on both meshes.

    Parameters
    ----------
    result : LandmarkResult
    source, target : PartNumbering
    source_rank, target_rank : int
        The parts it was computed between.

    Returns
    -------
    LandmarkResult
    """
    s0, t0 = int(source.vertex_starts[source_rank]), int(target.vertex_starts[target_rank])
    return replace(
        result,
        point=None if result.point is None else target.from_part(target_rank, result.point),
        alternatives=tuple((target.from_part(target_rank, p), c, kind) for p, c, kind in result.alternatives),
        graph_source=np.asarray(result.graph_source) + s0,
        graph_target=np.asarray(result.graph_target) + t0,
    )
