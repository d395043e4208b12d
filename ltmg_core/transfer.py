"""The landmark transfer pipeline: plan on the source, match and localize on each target.

``iter_transfer`` is a generator yielding :class:`~ltmg_core.prepare.Progress` and one
:class:`TargetResult` per target, so a GUI worker can report and cancel between steps;
``transfer`` runs it to the end. Per-mesh work is done once and reused for every landmark (7.1):
the prepared meshes, each landmark's plan (coordinates, minimal graph), and per target the
matching of each distinct minimal graph, the IDW correction of each distinct set of matched
nodes and, in the refined method, the anchors placed by the refined map.

Two methods (``Params.method``):

* ``"paper"``: each landmark is localized from its matched minimal graph with IDW-corrected
  geodesic coordinates (sections 5-6), exactly as published.
* ``"refined"`` (default): the matching of the full graph (orientation-aware) and its IDW
  coordinates give an initial map of source samples, refined spectrally (ZoomOut); that map
  places ``n_anchors`` anchors; a landmark is localized (6.3 steps 1-3) from its nearest nodes
  among feature points and anchors, whose geodesic coordinates are short and therefore nearly
  preserved by the deformation, keeping the landmark's turning sense.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from .confidence import confidence, confidence_of
from .errors import TransferError
from .geodesics import interpolate_at
from .localize import direction_signature, localize, locate_many
from .map_samples import source_anchors
from .map_session import MapSession, edge_tolerance, upper_pairs
from .minimal_graph import MinimalGraph, minimal_graph
from .params import Params
from .prepare import PreparedMesh, Progress, iter_prepare
from .shared_mesh import carry_point, same_triangulation
from .spectral import NearestRows, nearest_rows
from .surface import SurfacePoint
from .threads import Background

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Landmark:
    """A named point on the source surface.

    ``part`` 0 is the mesh's largest connected part, the one the engine works on; k > 0 its k-th
    other part (:mod:`ltmg_core.parts`), on whose own mesh ``point`` then lies.
    """

    label: str
    point: SurfacePoint
    part: int = 0


@dataclass(frozen=True)
class LandmarkPlan:
    """What the source knows about one landmark (computed once, used for every target).

    Attributes
    ----------
    landmark : Landmark
    coords : (K,) float
        Geodesic distance from the landmark to every source feature point.
    graph : MinimalGraph
    """

    landmark: Landmark
    coords: np.ndarray
    graph: MinimalGraph
    point: SurfacePoint | None = None  # the landmark on the source's working mesh


@dataclass(frozen=True)
class LandmarkResult:
    """A landmark on one target.

    Attributes
    ----------
    label : str
    point : SurfacePoint or None
        None when the landmark could not be transferred (see ``status``).
    confidence : float
        In [0, 1], see :func:`~ltmg_core.confidence.confidence`.
    rank : int
        0 for the answer.
    status : str
        "ok" or a short reason.
    source_nodes, target_nodes : (k,) int
        The matched feature points used: source feature indices and their target feature indices.
    residual : float
        Localization residual (Eq. 7), relative to sqrt(area) of the target.
    graph_source, graph_target : (k,) int
        Vertices of the nodes the landmark was localized from, on the source and on the target
        (its minimal graph: matched feature points, and anchors in the refined method).
    """

    label: str
    point: SurfacePoint | None
    confidence: float
    rank: int = 0
    status: str = "ok"
    source_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    target_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    residual: float = float("nan")
    graph_source: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    graph_target: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    alternatives: tuple = ()  # (SurfacePoint, confidence, kind) with kind "mirror" or "other"
    diagnostics: dict = field(default_factory=dict)

    def with_alternative(self, k: int) -> LandmarkResult:
        """This result with alternative ``k`` taken as the answer (a user's choice).

        The previous answer takes the alternative's place in :attr:`alternatives`, so choosing
        ``k`` again gives back the original. ``diagnostics["chosen"]`` records the swap.
        """
        if self.point is None or not 0 <= k < len(self.alternatives):
            raise IndexError(f"{self.label}: no alternative {k}")
        point, conf, kind = self.alternatives[k]
        alts = list(self.alternatives)
        alts[k] = (self.point, self.confidence, kind)  # the mirror of a mirror answer is the old answer
        diag = dict(self.diagnostics, chosen=kind)
        return replace(self, point=point, confidence=conf, alternatives=tuple(alts), diagnostics=diag)


@dataclass(frozen=True)
class LocatedLandmark:
    """A landmark localized on a target by the refined method, before its round trips through
    the reverse map (:meth:`TargetSession.locate`, :meth:`TargetSession.conclude`).

    Attributes
    ----------
    label : str
    origin : (3,) float
        The landmark on the source.
    point : SurfacePoint
        The answer on the working target.
    nodes : (j,) int
        The anchors it was localized from (rows of :class:`TargetAnchors`).
    residual, bootstrap, map_distortion, map_gap, local_distortion, drift, mirror_ratio : float
        The terms of its confidence and diagnostics (see :func:`~ltmg_core.confidence.confidence_of`).
    others : tuple
        ``(point, residual, map_gap, disagreement, kind)`` of each alternative asked for.
    """

    label: str
    origin: np.ndarray
    point: SurfacePoint
    nodes: np.ndarray
    residual: float
    bootstrap: float
    map_distortion: float
    map_gap: float
    local_distortion: float
    drift: float
    mirror_ratio: float
    others: tuple = ()


@dataclass(frozen=True)
class TargetResult:
    """All landmarks on one target, or why the target failed.

    Attributes
    ----------
    index : int
    name : str
    landmarks : list of LandmarkResult
    error : str or None
        Set when the whole target failed (every landmark then has the same status).
    timings : dict of str to float
    shared_triangulation : bool
        The target has the source's triangulation: every landmark was carried on its face and
        barycentric coordinates (:func:`shared_triangulation_result`), not transferred.
    """

    index: int
    name: str
    landmarks: list[LandmarkResult]
    error: str | None = None
    timings: dict = field(default_factory=dict)
    shared_triangulation: bool = False


def plan_landmark(source: PreparedMesh, landmark: Landmark, params: Params) -> LandmarkPlan:
    """Coordinates and minimal graph of one landmark on the source (section 5).

    Parameters
    ----------
    source : PreparedMesh
    landmark : Landmark
    params : Params

    Returns
    -------
    LandmarkPlan

    Raises
    ------
    TransferError
        When the source has no feature points.
    """
    K = source.n_features
    if K == 0:
        raise TransferError("the source has no feature points (a shape without tips, such as a sphere)")
    p = source.working_point(landmark.point)
    coords = interpolate_at(source.feature_fields, source.F, [p.face], [p.bary])[:, 0]
    if params.dense or params.method == "refined":
        graph = MinimalGraph(np.arange(K), 0, 0.0, True)
    else:
        field_v = source.solver.from_point(p.face, p.bary)
        orient = source.orientation if params.orientation else None
        graph = minimal_graph(
            coords, source.weights, edge_tolerance(source.weights, params, source.scale),
            source.feature_fields, field_v, params.epsilon * source.scale,
            params.enclose_radius * source.scale, params.max_matchings_counted, params.search_budget,
            orient,
        )
    return LandmarkPlan(landmark=landmark, coords=coords, graph=graph, point=p)


@dataclass(frozen=True)
class TargetAnchors:
    """The refined map's anchors on one target.

    Attributes
    ----------
    source_fields : (N, n_s) float
        Source distance fields of all nodes (matched feature points, then anchors).
    target_fields : (N, n_t) float
        Target distance fields of the same nodes.
    n_features : int
        How many of the nodes are feature points.
    source_vertices, target_vertices : (N,) int
        Where the nodes are on each mesh.
    reliable : (N,) bool
        Nodes a landmark may be localized from.
    drift : (N,) float
        How far each anchor maps back from itself (0 for feature points), relative to sqrt(area).
    """

    source_fields: np.ndarray
    target_fields: np.ndarray
    n_features: int
    source_vertices: np.ndarray
    target_vertices: np.ndarray
    reliable: np.ndarray
    drift: np.ndarray


class TargetSession(MapSession):
    """Transfers landmarks from one prepared source to one prepared target, caching matchings,
    IDW corrections and anchors so that landmarks share the work.

    Parameters
    ----------
    source, target : PreparedMesh
    params : Params
    """

    def __init__(self, source: PreparedMesh, target: PreparedMesh, params: Params):
        super().__init__(source, target, params)
        self._anchors: TargetAnchors | None = None
        self._pulled: NearestRows | None = None
        self._pushed: Background | None = None  # the reverse map (a NearestRows), refined in a thread
        self.timings["localize"] = 0.0

    def anchors(self) -> TargetAnchors | None:
        """Refined map and its anchors on this target (computed on first use).

        The best-scored matching of the full graph is not always the right one (large
        deformations push some true edges out of tolerance, and a twisted pose blurs the
        orientation signal), so the choice is made on maps, by the near-isometry the whole method
        assumes: geodesic distances between a few probe points should be preserved.

        1. Screening: the best-scored matchings go on, and of the others those whose probes,
           placed by their IDW-corrected coordinates, keep their mutual distances best, and the
           best-scored ones that send some feature point elsewhere (:func:`~ltmg_core.map_session.candidate_matchings`).
        2. Coarse maps: each of those is started two ways (nearest neighbour in IDW coordinates,
           and a functional map preserving geodesic bumps around the matched feature points) and
           refined to a small basis; the map with the least probe distortion, among those that
           keep the turning sense of small triangles (a mirror map does not), wins. When even
           that one distorts more than ``Params.wks_distortion`` (a far pose), each is also
           started from a functional map preserving the bumps and the wave kernel signature.
           Measured (100 landmarks, heat-method errors, from pose 01): Sumner cat and lion poses
           04-07, within 0.05 63.0 -> 69.3%, within 0.10 80.1 -> 89.1% (cat 05 30 -> 67%, cat 06
           57 -> 75%, lion 04 84 -> 79%); the evaluation cases, the other TOSCA partners and the
           poses 08-09 stay below the threshold. Tried on every target: the same on the
           evaluation cases (96.7%) and on the 22 other TOSCA partners (93.6 -> 93.5%), for
           0.3 s more per target (what a far pose pays). A far pose's candidates are often
           near-ties (a few percent apart) that differ where it matters, so the best-scored one
           and up to two others within 6% of it (different maps) are each refined to the full
           basis on 3000 source samples instead of 1000, and the one that changes the distances
           between 64 probes least wins (:meth:`MapSession._finalists`). Measured on those far poses (heat-
           method errors): within 0.05 68.4 -> 68.5%, within 0.10 88.8 -> 90.8%, mean error
           0.053 -> 0.049, for 9% more time there; the 4 far targets among the 22 TOSCA pairs
           from other sources lose 4 landmarks within 0.10 (96.05 -> 95.86% over the 22). Done
           on every target it did not reliably help ordinary ones (evaluation cases 96.4 ->
           96.6% or 95.9%, the 22 pairs 85.3 -> 85.8% or 84.2%, with the coarse maps' samples
           changed or not: per-pair swings of up to 15 points either way), for 11% more time.
        3. It is refined to the full basis, its mirrored and torn parts are repaired (and, if
           ``Params.vertex_refine_k`` asks for it, or the target is a far pose, it is refined once
           more on every source vertex: :meth:`MapSession._refine_on_vertices`), and it places the
           anchors. Anchors that do not
           map back near themselves, and matched feature points that the map sends away from
           their match, are marked unreliable. A reverse map is refined too
           (:meth:`MapSession._reverse_map`).
        """
        if self._anchors is not None:
            return self._anchors
        refined_map = self.refined_map()
        if refined_map is None:
            return None
        t0 = time.perf_counter()
        s, t, p = self.source, self.target, self.params
        src = source_anchors(s, p)
        C, refined, tsamp, m = refined_map.C, refined_map.images, refined_map.target_samples, refined_map.matching
        s_nodes, t_nodes = m.pairs()
        k = C.shape[0]
        self._pulled = NearestRows(t.basis[:, :k] @ C.T)  # kept for each landmark's map gap
        target_vertices = self._pulled(s.basis[src.vertices, :k])  # as map_points
        # The reverse map (BLAS and a numba loop, the interpreter lock mostly released) is refined
        # in a thread while the heat solves of the anchors' images run here, and then the
        # landmarks' localizations (:meth:`transfer_many`); only their round trips wait for it.
        self._pushed = Background(self._reverse_map, replace(src, samples=refined_map.source_samples),
                                  tsamp[refined], k)
        # Cycle check: an anchor whose image maps back far from it sits where the map is unsure.
        back = nearest_rows(t.basis[target_vertices, :k], s.basis[:, :k] @ C)
        drift = src.fields[np.arange(len(src.vertices)), back] / s.scale
        reliable = drift <= p.anchor_cycle_tolerance
        anchor_fields = self._target_fields(target_vertices)
        # A matched feature point that the refined map sends elsewhere (two ear tips swapped by
        # the matching, which the map put right) would pull its landmarks to the wrong place.
        feature_images = self._pulled(s.basis[s.feature_vertices[s_nodes], :k])
        feature_gap = t.feature_fields[t_nodes, feature_images] / t.scale
        feature_ok = feature_gap <= p.feature_map_tolerance
        self._field_cache.clear()
        self._anchors = TargetAnchors(
            source_fields=np.vstack([s.feature_fields[s_nodes], src.fields]),
            target_fields=np.vstack([t.feature_fields[t_nodes], anchor_fields]),
            n_features=len(s_nodes),
            source_vertices=np.concatenate([s.feature_vertices[s_nodes], src.vertices]),
            target_vertices=np.concatenate([t.feature_vertices[t_nodes], target_vertices]),
            reliable=np.concatenate([feature_ok, reliable]),
            drift=np.concatenate([np.zeros(len(s_nodes)), drift]),
        )
        self.timings["refine"] += time.perf_counter() - t0
        return self._anchors

    def map_image(self, point: SurfacePoint) -> int:
        """The target vertex the refined map itself sends a source point to (its basis
        coordinates' nearest pulled-back target row), without the localization from the nodes
        around it; needs :meth:`anchors` first."""
        k = self._pulled.shape[1]
        return int(self._pulled((point.bary @ self.source.basis[self.source.F[point.face], :k])[None])[0])

    def round_trip(self, point: SurfacePoint, origin: np.ndarray) -> float:
        """How far from ``origin`` (source xyz) the reverse map sends a target point, relative
        to sqrt(source area) (Euclidean: the distances that matter are short)."""
        t, s = self.target, self.source
        pushed = self._pushed.result()
        k = pushed.shape[1]
        back = pushed((point.bary @ t.basis[t.F[point.face], :k])[None])[0]
        return float(np.linalg.norm(s.V[back] - origin)) / s.scale

    def _local_distortion(self, anchors: TargetAnchors, nodes: np.ndarray) -> float:
        """Mean relative change, under the refined map, of the geodesic distances between some
        nodes (a landmark's nearest): :meth:`MapSession._distortion` around one landmark. Node pairs closer
        than 0.01 sqrt(area) on the source (a matched tip that is also an anchor) are left out."""
        d_s = self.kappa * anchors.source_fields[np.ix_(nodes, anchors.source_vertices[nodes])]
        d_t = anchors.target_fields[np.ix_(nodes, anchors.target_vertices[nodes])]
        iu = upper_pairs(len(nodes))
        d_s, d_t = 0.5 * (d_s + d_s.T)[iu], 0.5 * (d_t + d_t.T)[iu]
        keep = d_s > 0.01 * self.target.scale
        if not np.any(keep):
            return 0.0
        return float(np.mean(np.abs(d_t[keep] - d_s[keep]) / d_s[keep]))

    def _faces_around(self, xyz: np.ndarray, radius: float) -> np.ndarray:
        """Faces of the working target whose centroid lies within ``radius`` of a point."""
        t = self.target
        if "centroid_tree" not in t.cache:
            t.cache["centroid_tree"] = cKDTree(t.V[t.F].mean(axis=1))
        return np.asarray(t.cache["centroid_tree"].query_ball_point(xyz, radius), dtype=np.int64)

    def transfer(self, plan: LandmarkPlan) -> LandmarkResult:
        """One landmark on this target."""
        return self.conclude(self.locate(plan))

    def transfer_many(self, plans: Sequence[LandmarkPlan]) -> list[LandmarkResult]:
        """Several landmarks on this target: the same results as :meth:`transfer` one by one,
        every one located before any is concluded, so that the reverse map is refined (in a
        thread) beside the localizations instead of before them."""
        located = [self.locate(plan) for plan in plans]
        return [self.conclude(x) for x in located]

    def locate(self, plan: LandmarkPlan) -> LandmarkResult | LocatedLandmark:
        """The first half of :meth:`transfer`: the landmark localized. In the refined method its
        confidence needs the round trips through the reverse map, made by :meth:`conclude`;
        otherwise (and when it fails) the result is final."""
        label = plan.landmark.label
        if self.target.n_features == 0:
            return LandmarkResult(label, None, 0.0, status="no feature points on target")
        if self.params.method == "refined":
            return self._locate_refined(plan)
        return self._transfer_paper(plan)

    def conclude(self, located: LandmarkResult | LocatedLandmark) -> LandmarkResult:
        """The second half of :meth:`transfer`: the result of what :meth:`locate` gave."""
        if isinstance(located, LandmarkResult):
            return located
        s, t, x = self.source, self.target, located
        alternatives = []
        for alt, res, alt_gap, disagreement, kind in x.others:
            alt_conf = confidence_of(res, x.bootstrap, x.map_distortion, alt_gap, self.round_trip(alt, x.origin),
                                     x.local_distortion) * (1.0 - disagreement)
            alternatives.append((t.full_point(alt), alt_conf, kind))
        round_trip = self.round_trip(x.point, x.origin)
        conf = confidence_of(x.residual, x.bootstrap, x.map_distortion, x.map_gap, round_trip, x.local_distortion)
        diag = {"residual": x.residual, "bootstrap": x.bootstrap, "drift": x.drift,
                "map_distortion": x.map_distortion, "map_gap": x.map_gap, "round_trip": round_trip,
                "local_distortion": x.local_distortion, "mirror_ratio": x.mirror_ratio}
        s_nodes, t_nodes = self._refined.matching.pairs()
        return LandmarkResult(x.label, t.full_point(x.point), conf, 0, "ok", s_nodes, t_nodes, x.residual,
                              s.full_vertices(self._anchors.source_vertices[x.nodes]),
                              t.full_vertices(self._anchors.target_vertices[x.nodes]),
                              tuple(alternatives), diag)

    def _transfer_paper(self, plan: LandmarkPlan) -> LandmarkResult:
        label = plan.landmark.label
        matchings = self.matchings(plan.graph.nodes)
        if not matchings:
            return LandmarkResult(label, None, 0.0, status="minimal graph not found on target")
        best = matchings[0]
        s_local, t_nodes = best.pairs()
        s_nodes = plan.graph.nodes[s_local]
        fields = self.corrected_fields(s_nodes, t_nodes)
        t0 = time.perf_counter()
        t = self.target
        loc = localize(fields, t.F, self.kappa * plan.coords[s_nodes], self.params.interval,
                       slack=self.params.epsilon * t.scale)
        self.timings["localize"] += time.perf_counter() - t0
        point = t.full_point(SurfacePoint.on(t.V, t.F, loc.face, loc.bary))
        residual = loc.residual / t.scale
        conf = confidence(residual, best.n_matched, len(plan.graph.nodes))
        return LandmarkResult(label, point, conf, 0, "ok", s_nodes, t_nodes, residual,
                              self.source.full_vertices(self.source.feature_vertices[s_nodes]),
                              t.full_vertices(t.feature_vertices[t_nodes]))

    def _locate_refined(self, plan: LandmarkPlan) -> LandmarkResult | LocatedLandmark:
        label = plan.landmark.label
        anchors = self.anchors()
        if anchors is None:
            return LandmarkResult(label, None, 0.0, status="feature points not matched on target")
        t0 = time.perf_counter()
        s, t, p = self.source, self.target, self.params
        lm = plan.point if plan.point is not None else plan.landmark.point
        coords_all = interpolate_at(anchors.source_fields, s.F, [lm.face], [lm.bary])[:, 0]
        coords_all = np.where(anchors.reliable, coords_all, np.inf)
        nearest = np.argsort(coords_all, kind="stable")[: p.anchor_neighbors]
        coords = self.kappa * coords_all[nearest]
        weights = 1.0 / np.maximum(coords, 0.02 * t.scale) ** 2
        sig_s = direction_signature(anchors.source_fields[nearest], s.F, np.array([lm.face]),
                                    s.face_gradients, s.face_normals)[0]
        loc = localize(
            anchors.target_fields[nearest], t.F, coords, p.interval, slack=p.epsilon * t.scale,
            weights=weights, orientation=(sig_s, t.face_gradients, t.face_normals),
            n_others=p.alternatives, separation=p.alternative_separation * t.scale, V=t.V,
        )
        here = SurfacePoint.on(t.V, t.F, loc.face, loc.bary)
        # Where the refined map itself sends the landmark: the localization from nearby nodes
        # should agree with it (Euclidean, relative to sqrt(area)).
        direct = t.V[self.map_image(lm)]
        # How firmly the neighbourhood pins the landmark down: the same localization from random
        # subsets of the nearest nodes, searched around the answer (bootstrap spread).
        pool = np.argsort(coords_all, kind="stable")[: 2 * p.anchor_neighbors]
        pool = pool[np.isfinite(coords_all[pool])]
        around = self._faces_around(here.xyz, 0.1 * t.scale)
        if len(around) == 0:
            around = np.arange(len(t.F))
        pool_coords = self.kappa * coords_all[pool]
        draws = np.zeros((p.bootstrap_draws, len(pool)))
        for d, chosen in enumerate(bootstrap_subsets(int(lm.face), len(pool), p.bootstrap_draws)):
            draws[d, chosen] = 1.0 / np.maximum(pool_coords[chosen], 0.02 * t.scale) ** 2
        boot = 0.0
        if p.bootstrap_draws and len(pool) >= 3:
            faces_b, bary_b = locate_many(anchors.target_fields[pool], t.F, around, pool_coords, draws)
            boots = np.einsum("dj,djk->dk", bary_b, t.V[t.F[faces_b]])
            boot = float(np.sqrt(np.mean(np.sum((boots - here.xyz) ** 2, axis=1)))) / t.scale
        self.timings["localize"] += time.perf_counter() - t0
        distortion = self._refined.distortion
        residual = loc.residual / t.scale
        mirror_ratio = np.inf
        others = []
        for k, (face, bary, res, disagreement) in enumerate(loc.others):
            kind = "mirror" if (k == 0 and loc.has_mirror) else "other"
            if kind == "mirror":
                mirror_ratio = res / max(loc.residual, 1e-12)
            if k >= p.alternatives:
                continue  # the mirror's residual ratio is a diagnostic even when no alternative is asked for
            # Its confidence is scaled by the share of node pairs that keep their turning sense
            # there: a mirror image fits the distances as well as the answer, but turns the wrong way.
            alt = SurfacePoint.on(t.V, t.F, face, bary)
            others.append((alt, res / t.scale, float(np.linalg.norm(alt.xyz - direct)) / t.scale, disagreement, kind))
        return LocatedLandmark(
            label=label, origin=lm.xyz, point=here, nodes=nearest, residual=residual, bootstrap=boot,
            map_distortion=distortion, map_gap=float(np.linalg.norm(here.xyz - direct)) / t.scale,
            local_distortion=self._local_distortion(anchors, nearest), drift=float(np.mean(anchors.drift[nearest])),
            mirror_ratio=float(mirror_ratio), others=tuple(others))


@functools.lru_cache(maxsize=4096)
def bootstrap_subsets(seed: int, n: int, draws: int) -> tuple[np.ndarray, ...]:
    """The random node subsets of a landmark's bootstrap (60% of its ``n`` nodes, at least
    four, in each of ``draws``), seeded by its face so that every target of a landmark draws
    the same ones; made once per landmark (read-only)."""
    rng = np.random.default_rng(seed)
    out = tuple(rng.choice(n, size=min(n, max(4, int(0.6 * n))), replace=False) for _ in range(draws))
    for a in out:
        a.flags.writeable = False
    return out


def iter_transfer(
    source: PreparedMesh | tuple[np.ndarray, np.ndarray],
    landmarks: Sequence[Landmark],
    targets: Sequence[PreparedMesh | tuple[np.ndarray, np.ndarray]],
    params: Params | None = None,
    names: Sequence[str] | None = None,
) -> Iterator[Progress | TargetResult | PreparedMesh]:
    """Transfer landmarks to every target, yielding progress as it goes.

    Parameters
    ----------
    source : PreparedMesh or (V, F)
    landmarks : sequence of Landmark
    targets : sequence of PreparedMesh or (V, F)
    params : Params, optional
    names : sequence of str, optional
        Target names (default: "target 0", ...).

    Yields
    ------
    Progress
        Between stages.
    PreparedMesh
        Each mesh once prepared (the source first), so callers can keep it. A target with the
        source's triangulation is not prepared (``Params.shared_triangulation``), nor is the
        source when every target has its triangulation.
    TargetResult
        One per target, in order. A target that fails yields a result with ``error`` set and the
        others carry on.
    """
    params = params or Params()
    names = list(names) if names is not None else [f"target {i}" for i in range(len(targets))]
    source_mesh = source.full_mesh if isinstance(source, PreparedMesh) else source
    plans: list[LandmarkPlan | Exception] | None = None
    for i, tgt in enumerate(targets):
        t_start = time.perf_counter()
        target_mesh = tgt.full_mesh if isinstance(tgt, PreparedMesh) else tgt
        if params.shared_triangulation and same_triangulation(*source_mesh, *target_mesh):
            yield shared_triangulation_result(landmarks, *target_mesh, i, names[i], t_start)
            continue
        if plans is None:  # the source is prepared for the first target that needs it
            if not isinstance(source, PreparedMesh):
                source = yield from iter_prepare(source[0], source[1], params, "source", None)
                yield source
            plans = []
            for k, lm in enumerate(landmarks):
                yield Progress("plan", None, (k + 1) / max(len(landmarks), 1), f"minimal graph of {lm.label}")
                try:
                    plans.append(plan_landmark(source, lm, params))
                except TransferError as exc:
                    plans.append(exc)
        if not isinstance(tgt, PreparedMesh):
            tgt = yield from iter_prepare(tgt[0], tgt[1], params, names[i], i)
            yield tgt
        yield from _transfer_one(source, tgt, plans, landmarks, params, i, names[i], t_start)


def shared_triangulation_result(landmarks: Sequence[Landmark], V: np.ndarray, F: np.ndarray, index: int = 0,
                                name: str = "target", t_start: float | None = None) -> TargetResult:
    """Every landmark on the same face at the same barycentric coordinates of a target that
    shares the source's triangulation (:mod:`ltmg_core.shared_mesh`): exact, confidence 1.

    Parameters
    ----------
    landmarks : sequence of Landmark
        On the source mesh as given.
    V : (n, 3) float
    F : (m, 3) int
        The target as given, with the source's triangulation.
    index : int
    name : str
    t_start : float, optional
        ``time.perf_counter()`` when the target was started (for ``timings["total"]``).
    """
    t_start = time.perf_counter() if t_start is None else t_start
    results = [LandmarkResult(lm.label, carry_point(lm.point, V, F), 1.0, diagnostics={"shared_triangulation": True})
               for lm in landmarks]
    return TargetResult(index=index, name=name, landmarks=results, shared_triangulation=True,
                        timings={"total": time.perf_counter() - t_start})


def _transfer_one(source, target, plans, landmarks, params, index, name, t_start):
    session = TargetSession(source, target, params)
    located = []
    error = None
    if target.n_features == 0:
        error = "no feature points on this mesh (a shape without tips, such as a sphere)"
    for k, (plan, lm) in enumerate(zip(plans, landmarks, strict=True)):
        if k % 10 == 0:
            yield Progress("transfer", index, (k + 1) / max(len(plans), 1), f"{name}: landmark {k + 1}")
        if isinstance(plan, Exception):
            located.append(LandmarkResult(lm.label, None, 0.0, status=str(plan)))
        elif error is not None:
            located.append(LandmarkResult(lm.label, None, 0.0, status=error))
        else:
            located.append(session.locate(plan))  # concluded below, as TargetSession.transfer_many
    results = [session.conclude(x) for x in located]
    timings = dict(target.timings)
    timings.update(session.timings)
    timings["total"] = time.perf_counter() - t_start
    yield TargetResult(index=index, name=name, landmarks=results, error=error, timings=timings)


def transfer(source, landmarks, targets, params=None, names=None) -> list[TargetResult]:
    """Plain-function form of :func:`iter_transfer`: the list of target results."""
    return [r for r in iter_transfer(source, landmarks, targets, params, names) if isinstance(r, TargetResult)]
