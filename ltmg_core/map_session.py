"""The refined map from one prepared mesh to another (beyond the paper; see
:meth:`~ltmg_core.transfer.TargetSession.anchors` for its steps).

:class:`MapSession` matches the source's full graph into the target's (6.1-6.2, orientation-
aware), corrects the matched nodes' geodesic fields by IDW (6.3), starts coarse spectral maps
from the best matchings, keeps the one that changes probe distances least, refines it to the
full basis (ZoomOut) and repairs its mirrored and torn parts (:mod:`ltmg_core.map_repair`); each
step is cached on the session.
:class:`~ltmg_core.transfer.TargetSession` builds on it to place landmarks, and
:func:`~ltmg_core.map_repair.source_symmetry` uses it alone, from a mesh to its mirror copy.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .idw import fit_idw, quantile_levels
from .map_repair import MapRepairs
from .map_samples import (
    SourceAnchors,
    descriptor_operators,
    far_samples,
    probe_count,
    random_subset,
    refinement_samples,
    sample_fits,
    source_anchors,
    spatial_neighbours,
    vertex_fits,
    vertex_neighbours,
)
from .matching import Matching, match_graphs
from .params import Params
from .prepare import PreparedMesh
from .spectral import (
    NearestRows,
    WeightedLeastSquares,
    descriptor_disagreement,
    fmap_from_functions,
    map_points,
    nearest_columns,
    oriented_fmap,
    zoomout,
)
from .symmetry import ORIENTATION_RANKS, map_orientation
from .threads import InOrder, map_beside

log = logging.getLogger(__name__)


def edge_tolerance(W: np.ndarray, params: Params, scale: float) -> np.ndarray:
    """Allowed |w_source - w_target| for each source edge weight, (k, k)."""
    return params.edge_tolerance * W + params.edge_tolerance_abs * scale


def descriptor_cost(source: PreparedMesh, target: PreparedMesh) -> np.ndarray:
    """Node-label dissimilarity: relative distance of wave descriptors, (K_s, K_t)."""
    Ds, Dt = source.feature_descriptors, target.feature_descriptors
    diff = np.linalg.norm(Ds[:, None, :] - Dt[None, :, :], axis=2)
    norm = 0.5 * (np.linalg.norm(Ds, axis=1)[:, None] + np.linalg.norm(Dt, axis=1)[None, :])
    return diff / np.maximum(norm, 1e-12)


@dataclass(frozen=True)
class RefinedMap:
    """The refined map of one target (see :meth:`MapSession.refined_map`).

    Attributes
    ----------
    C : (k, k) float
        Functional map, ``source.basis @ C ~ target.basis`` at corresponding points.
    images : (p,) int
        Image of each source refinement sample, as an index into ``target_samples``.
    target_samples : (q,) int
        Target vertices the map goes to.
    matching : Matching
        The matching of feature points it was started from.
    distortion : float
        Its coarse map's probe distortion (plus 1 when that map reversed the turning sense).
    source_samples : (p,) int
        The source refinement samples (:func:`~ltmg_core.map_samples.far_samples` for a far pose).
    """

    C: np.ndarray
    images: np.ndarray
    target_samples: np.ndarray
    matching: Matching
    distortion: float
    source_samples: np.ndarray


class MapSession(MapRepairs):
    """The refined map from one prepared source to one prepared target, with the matchings and
    IDW corrections it is made from, each computed on first use and cached.

    Parameters
    ----------
    source, target : PreparedMesh
    params : Params
    """

    def __init__(self, source: PreparedMesh, target: PreparedMesh, params: Params):
        self.source, self.target, self.params = source, target, params
        self._matchings: dict[tuple, list[Matching]] = {}
        self._idw: dict[tuple, np.ndarray] = {}
        self._refined: RefinedMap | None = None
        self._field_cache: dict[int, np.ndarray] = {}
        self._screen_cache: dict[tuple, np.ndarray] = {}
        self.repaired_share = 0.0  # share of the refined map's samples in a part put back (mirrored or torn)
        self._node_cost = descriptor_cost(source, target) if target.n_features and source.n_features else None
        # Source lengths are compared with target lengths in units of sqrt(area): the method
        # assumes isometry up to a global scale, so a target scanned in other units (or a bigger
        # animal of the same shape) works the same.
        self.kappa = target.scale / source.scale
        self.timings = {"match": 0.0, "idw": 0.0, "refine": 0.0}

    @property
    def map_distortion(self) -> float:
        """Mean relative change of geodesic distances between probe points under the chosen map
        (plus 1 when it reverses the turning sense): about 0.04-0.1 for the evaluation poses,
        0.13-0.2 for far poses. NaN when the refined method is not used or nothing matched."""
        if self.params.method == "refined" and self.target.n_features and self.source.n_features:
            self.refined_map()
        return self._refined.distortion if self._refined is not None else float("nan")

    @property
    def descriptor_start(self) -> bool:
        """Whether the refined map started from the wave kernel signature alone (too few feature
        points matched, :meth:`_descriptor_start`)."""
        return self._refined is not None and self._refined.matching.n_matched == 0

    def matchings(self, nodes: np.ndarray, keep: int | None = None) -> list[Matching]:
        """Best matchings of the source subgraph on ``nodes`` into the target's full graph (6.1-6.2),
        the ``keep`` best-scored (default ``Params.matchings_kept``)."""
        keep = self.params.matchings_kept if keep is None else keep
        key = (tuple(int(i) for i in nodes), keep)
        if key in self._matchings:
            return self._matchings[key]
        t0 = time.perf_counter()
        p, s, t = self.params, self.source, self.target
        sub = np.ix_(nodes, nodes)
        Ws = s.weights[sub] * self.kappa
        tol = edge_tolerance(Ws, p, t.scale)
        l_max = float(Ws.max()) if len(nodes) > 1 else 0.0
        # 6.1: target edges longer than l_max (plus tolerance) cannot match any edge of G_M.
        Wt = np.where(t.weights <= l_max * (1 + p.edge_tolerance) + p.edge_tolerance_abs * t.scale,
                      t.weights, np.inf)
        np.fill_diagonal(Wt, 0.0)
        max_unmatched = int(np.floor(p.max_unmatched_fraction * len(nodes)))
        orient = {}
        if p.orientation:
            orient = dict(orient_s=s.orientation[np.ix_(nodes, nodes, nodes)], orient_t=t.orientation)
        result = match_graphs(
            Ws, Wt, tol, max_unmatched=max_unmatched, node_cost=self._node_cost[nodes],
            orientation_penalty=p.orientation_penalty, unmatched_penalty=p.unmatched_penalty,
            keep=keep, budget=p.search_budget, **orient,
        )
        self._matchings[key] = result
        self.timings["match"] += time.perf_counter() - t0
        return result

    def corrected_fields(self, s_nodes: np.ndarray, t_nodes: np.ndarray) -> np.ndarray:
        """IDW-corrected target fields of the matched nodes (6.3, Eqs. 5 and 6a), (k, n)."""
        key = _node_key(s_nodes, t_nodes)
        if key not in self._idw:
            t0 = time.perf_counter()
            self._idw[key] = self._fit_idw(s_nodes, t_nodes)
            self.timings["idw"] += time.perf_counter() - t0
        return self._idw[key]

    def _prefetch_corrected(self, matchings: Sequence[Matching]) -> None:
        """:meth:`corrected_fields` of several matchings at once, shared out between two threads
        (their power fits are mostly numpy sorts and exponentials, which release the interpreter
        lock); the same fields as one by one."""
        pending = {}
        for m in matchings:
            s_nodes, t_nodes = m.pairs()
            pending.setdefault(_node_key(s_nodes, t_nodes), (s_nodes, t_nodes))
        pending = {key: nodes for key, nodes in pending.items() if key not in self._idw}
        t0 = time.perf_counter()
        fitted = map_beside(lambda nodes: self._fit_idw(*nodes), pending.values())
        self._idw.update(zip(pending, fitted, strict=True))
        self.timings["idw"] += time.perf_counter() - t0

    def _fit_idw(self, s_nodes: np.ndarray, t_nodes: np.ndarray) -> np.ndarray:
        s, t, p = self.source, self.target, self.params
        k = self.kappa
        corrected, _ = fit_idw(
            t.feature_fields[t_nodes], t.vertex_area, k * s.weights[np.ix_(s_nodes, s_nodes)],
            t.weights[np.ix_(t_nodes, t_nodes)], k * s.quantiles[s_nodes], p.idw_powers,
            quantile_levels(p.n_quantiles), floor=1e-3 * t.scale,
            fit_vertices=refinement_samples(t, p.idw_fit_samples),
        )
        return corrected

    def refined_map(self, accept_below: float | None = None) -> RefinedMap | None:
        """The refined map from source samples to target samples (computed on first use; steps 1
        and 2 of :meth:`~ltmg_core.transfer.TargetSession.anchors`, or :meth:`_descriptor_start`
        when too few feature points are matched, then the refinement to the full basis and the
        repair of its mirrored patches).
        None when nothing is matched and a mesh has no wave kernel signature, or when every
        coarse map distorts the probes more than ``accept_below`` (a caller that would refuse
        such a map: its refinement is not made)."""
        if self._refined is not None:
            return self._refined
        s, t, p = self.source, self.target, self.params
        least = max(p.min_matched_features, 1)
        found = []
        if min(s.n_features, t.n_features) >= least:
            found = self.matchings(np.arange(s.n_features), p.matchings_kept + p.distinct_pool)
        matchings = [m for m in found[: p.matchings_kept] if m.n_matched >= least]
        further = [m for m in found[p.matchings_kept:] if m.n_matched >= least]
        if not matchings and (s.wave_kernel is None or t.wave_kernel is None):
            return None
        t0 = time.perf_counter()
        src = source_anchors(s, p, probe_count(p))  # the others are needed by anchors() only
        tsamp = refinement_samples(t, p.zoomout_target_samples)
        Bt = t.basis[tsamp]
        # The coarse maps only choose between candidates and start the final refinement, so they
        # look for images among a subset of the target samples (2.5 per source sample): the
        # nearest-neighbour searches cost 2x less on a 5k target, 5x less on a 12k proxy; same
        # accuracy (TOSCA, Sumner, the 22 held-out TOSCA partners, an 80k target; 1200 samples
        # lost the 80k one, 90 -> 75%).
        csub = random_subset(len(tsamp), p.coarse_target_samples, seed=1)
        tsamp_c, Bt_c = tsamp[csub], Bt[csub]
        # ZoomOut's fits weight the samples by their area: an L2 fit on the surface (as its
        # mass-matrix projection), not one that leans on densely meshed parts. Measured (100
        # landmarks within 0.05, heat-method errors): Sumner poses 91.7 -> 95.0%, an 80k-vertex
        # target through its simplified proxy 79 -> 90%; TOSCA-5k 97.0 -> 96.4% on the first two
        # partners, 95.0 -> 93.5% on the 22 others (its cats lose, their tips are meshed densely).
        # Fitting both ways and keeping the map with less probe distortion did not do better.
        fits = sample_fits(s, src.samples, p.spectral_k)
        k_coarse = min(p.coarse_k, p.spectral_k)
        candidates = []  # (score, matching, coarse map)
        P_s = s.V[src.samples]
        nearest = cKDTree(P_s).query(P_s, k=min(max(ORIENTATION_RANKS) + 1, len(P_s)))[1]
        if not matchings:
            # Too few feature points to match (a smooth organ has its two ends): the map
            # starts from the wave kernel signature alone, made to keep the turning sense.
            candidates.append(self._descriptor_start(src, Bt_c, tsamp_c, k_coarse, fits, nearest))
        self._prefetch_corrected(matchings)  # every one is screened or started from
        matchings = candidate_matchings(matchings, lambda m: self._screen(src, m), t.weights / t.scale, p, further,
                                        prefetch=lambda screened: self._prefetch_screens(src, screened))
        # A far pose (its best map so far distorts the probes more than the evaluation poses'
        # ever do) gets a third start per matching, aided by the wave kernel signature.
        far_pose = False
        deferred = {}  # candidate index -> its map, a mirror map whose distortion is not measured yet
        for far in (False, True):
            if far:
                self._score_mirrored(src, candidates, deferred)
                if (min(c[0] for c in candidates) <= p.wks_distortion or s.wave_kernel is None
                        or t.wave_kernel is None):
                    break
            far_pose = far
            # The refinements run one after another in a thread (BLAS: the interpreter lock
            # released) while this one makes the next starts and solves the probes of those done.
            with InOrder() as refining:
                started = []
                for m in matchings:
                    s_nodes, t_nodes = m.pairs()
                    corrected = self.corrected_fields(s_nodes, t_nodes)
                    for init, k_start in self._initial_maps(s_nodes, corrected, src.samples, tsamp_c, far):
                        started.append((m, refining.submit(self._coarse_zoomout, src, Bt_c, tsamp_c, init, k_start,
                                                           k_coarse, fits, nearest)))
                # The final refinement's search neighbourhoods (cached), made while the thread refines.
                spatial_neighbours(t, tsamp, p.zoomout_neighbours)
                for m, refinement in started:
                    score, coarse, C = self._score_coarse(src, *refinement.result())
                    if not np.isfinite(score):
                        deferred[len(candidates)] = C
                    candidates.append((score, m, coarse))
        self._score_mirrored(src, candidates, deferred)
        if accept_below is not None and min(c[0] for c in candidates) > accept_below:
            return None
        if far_pose:
            finalists, src = self._finalists(candidates, tsamp_c), far_samples(s, p, probe_count(p))
        else:
            finalists = [self._least_distortion(src, tsamp_c, candidates)]
        best = best_final = None
        for score, m, coarse in finalists:
            C, refined = self._final_map(src, Bt_c, tsamp, csub, coarse, k_coarse)
            final = self._distortion(src, C, p.n_final_probes) if len(finalists) > 1 else 0.0
            if best is None or final < best_final:
                best, best_final = (score, m, C, refined), final
        score, m, C, refined = best
        C, refined = self._repair_mirrored(src, tsamp, C, refined)
        C, refined = self._repair_torn(src, tsamp, C, refined)
        C, refined = self._refine_on_vertices(src, tsamp, C, refined, far_pose)
        self._refined = RefinedMap(C, refined, tsamp, m, float(score), src.samples)
        self.timings["refine"] += time.perf_counter() - t0
        return self._refined

    def _reverse_map(self, src: SourceAnchors, images: np.ndarray, k: int) -> NearestRows:
        """A map refined on its own from target to source: nearest-row queries against the source
        basis pulled back by it, (n_s, k).

        It starts where the forward map puts each target sample (the source sample whose image
        is nearest in space) and is refined by ZoomOut from the same coarse size as the forward
        map, so it settles where the surfaces say rather than where the forward map did: where
        the two disagree about a landmark, the answer is not pinned down (its round trip, a
        term of :func:`~ltmg_core.confidence.confidence_of`).

        Parameters
        ----------
        src : SourceAnchors
        images : (p,) int
            Target vertex of each source sample under the forward map.
        k : int
            Basis size of the forward map.
        """
        s, t, p = self.source, self.target, self.params
        tsamp = refinement_samples(t, len(src.samples))
        _, start = cKDTree(t.V[images]).query(t.V[tsamp])
        Cr, _ = zoomout(t.basis[tsamp], s.basis, src.samples[start], p.coarse_k + p.zoomout_step, k,
                        p.zoomout_step, neighbours=vertex_neighbours(s, p),
                        weights=t.vertex_area[tsamp], source_fit=sample_fits(t, tsamp, p.spectral_k))
        return NearestRows(s.basis[:, : Cr.shape[0]] @ Cr.T)

    def _coarse_map(self, src: SourceAnchors, Bt_c: np.ndarray, tsamp_c: np.ndarray, init: np.ndarray,
                    k_start: int, k_coarse: int, fits: WeightedLeastSquares,
                    nearest: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """One candidate of :meth:`refined_map`: the start ``init`` (image of each source sample,
        index into ``tsamp_c``) refined by ZoomOut from ``k_start`` to ``k_coarse``, as
        ``(score, coarse, C)``. The score is the probe distortion, plus 1 when the map reverses
        the turning sense of small triangles: such a map scores inf here, its distortion measured
        only if it is needed (:meth:`_score_mirrored`)."""
        return self._score_coarse(src, *self._coarse_zoomout(src, Bt_c, tsamp_c, init, k_start, k_coarse, fits,
                                                             nearest))

    def _coarse_zoomout(self, src: SourceAnchors, Bt_c: np.ndarray, tsamp_c: np.ndarray, init: np.ndarray,
                        k_start: int, k_coarse: int, fits: WeightedLeastSquares,
                        nearest: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """The refinement of :meth:`_coarse_map`, as ``(C, coarse, mirrored)`` (no heat solve: it
        can run in a thread while another candidate's probes are solved)."""
        s, t, p = self.source, self.target, self.params
        C, coarse = zoomout(s.basis[src.samples], Bt_c, init, k_start, k_coarse, p.zoomout_step,
                            weights=s.vertex_area[src.samples], source_fit=fits)
        kept = map_orientation(s.V[src.samples], t.V[tsamp_c[coarse]], s.vertex_normals[src.samples],
                               t.vertex_normals[tsamp_c[coarse]], nearest=nearest)
        return C, coarse, kept < 0.5

    def _score_coarse(self, src: SourceAnchors, C: np.ndarray, coarse: np.ndarray,
                      mirrored: bool) -> tuple[float, np.ndarray, np.ndarray]:
        """``(score, coarse, C)`` of :meth:`_coarse_map`."""
        return (np.inf if mirrored else self._distortion(src, C)), coarse, C

    def _score_mirrored(self, src: SourceAnchors, candidates: list, deferred: dict) -> None:
        """Score the deferred mirror maps of ``candidates`` (in place; ``deferred`` emptied) when
        they could matter. A mirror map scores its distortion plus 1, so when another candidate
        scores below 1 / (1 + margin) it can neither be the best nor come within the margin of
        it (``Params.final_margin`` or ``Params.descriptor_margin``, the larger): the choices are
        those of scoring every map, without the heat solves of its probe images (up to 100 fewer
        on a target)."""
        others = [c[0] for i, c in enumerate(candidates) if i not in deferred]
        margin = max(self.params.final_margin, self.params.descriptor_margin)
        if not deferred or (others and min(others) * (1.0 + margin) < 1.0):
            return
        for i, C in deferred.items():
            _, m, coarse = candidates[i]
            candidates[i] = (self._distortion(src, C) + 1.0, m, coarse)
        deferred.clear()

    def _descriptor_start(self, src: SourceAnchors, Bt_c: np.ndarray, tsamp_c: np.ndarray, k_coarse: int,
                          fits: WeightedLeastSquares, nearest: np.ndarray) -> tuple[float, Matching, np.ndarray]:
        """The coarse map when too few feature points are matched: started from an oriented
        functional map of the wave kernel signature (:meth:`_oriented_descriptor_map`) for each
        basis size of ``Params.descriptor_start_k`` and orientation weight of
        ``Params.orientation_weights``, the one with the least probe distortion (among those
        that keep the turning sense of small triangles) kept.

        Measured (100 landmarks, heat-method errors) by forcing it on every target of the
        evaluation, matched feature points ignored: TOSCA-5k 93.3% within 0.05 (cat0 -> cat1
        65%, the seven others 93-100%; from the feature points 97.1%), Sumner 93.2% (96.0%);
        with a single start (k 20, weight 1) 85.8%, without the orientation term 29.0% (most
        maps mirrored). As one more candidate on every target it lost 0.4 points on the
        evaluation, and on the far poses (Sumner cat and lion 04-07) 2 points: a fallback only.
        Measured again (2026-12-22, exact errors): TOSCA-5k 88.4% (cat0 -> cat1 31%, not
        mirrored), Sumner 92.2%.

        Returns
        -------
        (score, matching, coarse)
            As the candidates of :meth:`refined_map`: probe distortion (plus 1 when the map
            reverses the turning sense), an empty matching, image of each source sample (index
            into ``tsamp_c``).
        """
        s, t, p = self.source, self.target, self.params
        Bs = s.basis[src.samples]
        empty = Matching(np.full(s.n_features, -1, dtype=np.int64), np.inf, 0)
        starts, deferred = [], {}
        for k0 in p.descriptor_start_k:
            for weight in p.orientation_weights:
                C0 = self._oriented_descriptor_map(k0, weight)
                score, coarse, C = self._coarse_map(src, Bt_c, tsamp_c, map_points(Bs, Bt_c, C0), C0.shape[0],
                                                    k_coarse, fits, nearest)
                log.debug("%s: wave kernel start, k %d, orientation weight %.1f: score %.3f", t.name, k0, weight,
                          score)
                if not np.isfinite(score):
                    deferred[len(starts)] = C
                starts.append((score, empty, coarse))
        self._score_mirrored(src, starts, deferred)
        best = min(starts, key=lambda c: c[0])
        log.info("%s: too few feature points matched; the map started from the wave kernel signature "
                 "(probe distortion %.3f)", t.name, best[0])
        return best

    def _oriented_descriptor_map(self, k: int, weight: float) -> np.ndarray:
        """Functional map of size k preserving the wave kernel signature and commuting (with that
        relative weight) with the orientation operators of some of its energies, (k, k)."""
        s, t, p = self.source, self.target, self.params
        k = min(k, p.spectral_k, s.basis.shape[1], t.basis.shape[1])
        coeffs, ops = [], []
        for mesh in (s, t):
            weights = (mesh.vertex_area / mesh.vertex_area.sum())[:, None]
            coeffs.append((mesh.basis[:, :k] * weights).T @ mesh.wave_kernel)
            ops.append(descriptor_operators(mesh, p)[:, :k, :k])
        return oriented_fmap(coeffs[0], coeffs[1], ops[0], ops[1], weight)

    def _initial_maps(self, s_nodes, corrected, samples, tsamp, descriptor=False):
        """(image of each source sample among the target samples, first basis size), one per way
        of starting the refinement: nearest neighbours in IDW coordinates and a functional map
        preserving geodesic bumps around the matched feature points, or (``descriptor``) one
        preserving the bumps and the wave kernel signature."""
        s, t, p = self.source, self.target, self.params
        if not descriptor:
            _, nn = cKDTree(corrected[:, tsamp].T).query(self.kappa * s.feature_fields[s_nodes][:, samples].T)
            yield nn, p.zoomout_start
        funcs_s, funcs_t = [], []
        for sigma in p.bump_widths:
            funcs_s.append(np.exp(-((s.feature_fields[s_nodes] / (sigma * s.scale)) ** 2)))
            funcs_t.append(np.exp(-((corrected / (sigma * t.scale)) ** 2)))
        funcs_s, funcs_t = np.vstack(funcs_s).T, np.vstack(funcs_t).T
        if descriptor:
            # The bumps tell left from right but only where feature points were matched, and a
            # far pose (a curled-up or stretched-out cat) keeps 3 of 5; the wave kernel
            # describes every vertex.
            funcs_s = np.hstack([p.wks_weight * s.wave_kernel, funcs_s])
            funcs_t = np.hstack([p.wks_weight * t.wave_kernel, funcs_t])
        k0 = min(p.bump_map_k, p.spectral_k)
        C0 = fmap_from_functions(s.basis, s.vertex_area, funcs_s, t.basis, t.vertex_area, funcs_t, k0)
        yield map_points(s.basis[samples], t.basis[tsamp], C0), k0

    def _final_map(self, src: SourceAnchors, Bt_c: np.ndarray, tsamp: np.ndarray, csub: np.ndarray,
                   coarse: np.ndarray, k_coarse: int) -> tuple[np.ndarray, np.ndarray]:
        """A coarse map (images of the refinement samples among the coarse target samples
        ``tsamp[csub]``) refined to the full basis on ``src.samples``; when those are not the
        coarse maps' samples, each starts at its image under the coarse functional map."""
        s, p = self.source, self.params
        coarse_samples = refinement_samples(s, p.zoomout_samples)
        if len(src.samples) != len(coarse_samples):  # a superset of them (far_samples)
            C = sample_fits(s, coarse_samples, p.spectral_k).fit(k_coarse, Bt_c[coarse, :k_coarse])
            coarse = NearestRows(Bt_c[:, :k_coarse] @ C.T)(s.basis[src.samples, :k_coarse])
        return self._refine_full(src, tsamp, csub[coarse])

    def _refine_full(self, src: SourceAnchors, tsamp: np.ndarray, start: np.ndarray,
                     halves: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """ZoomOut from just above the coarse basis to the full one on ``src.samples``, each
        sample starting at ``start`` (index into ``tsamp``) and searching around its image.
        Each step shared out with a second thread unless ``halves`` is False (a caller that
        runs two of them at once)."""
        s, t, p = self.source, self.target, self.params
        return zoomout(s.basis[src.samples], t.basis[tsamp], start, min(p.coarse_k, p.spectral_k) + p.zoomout_step,
                       p.spectral_k, p.zoomout_step, neighbours=spatial_neighbours(t, tsamp, p.zoomout_neighbours),
                       weights=s.vertex_area[src.samples], source_fit=sample_fits(s, src.samples, p.spectral_k),
                       halves=halves)

    def _refine_all(self, src: SourceAnchors, tsamp: np.ndarray,
                    starts: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """:meth:`_refine_full` of each start; several at once in two threads, each refinement
        on a core of its own instead of shared out (:func:`~ltmg_core.threads.map_beside`):
        the same maps as one by one."""
        if len(starts) < 2:
            return [self._refine_full(src, tsamp, start) for start in starts]
        return map_beside(lambda start: self._refine_full(src, tsamp, start, halves=False), starts)

    def _refine_on_vertices(self, src: SourceAnchors, tsamp: np.ndarray, C: np.ndarray,
                            refined: np.ndarray, far: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The final map refined once more, by ZoomOut on every source vertex instead of the
        refinement samples, restarted from the basis size ``Params.vertex_refine_k`` (off when
        that is 0, the default).

        Fitted on its samples alone, the map slides by a few hundredths of sqrt(area) where
        nothing pins it (TOSCA horse14 -> horse5: the map's own image of 100 landmarks is 58 / 87%
        within 0.025 / 0.05; refined like this 82 / 100%; pyFM's map, refined on every vertex,
        89 / 100%). Started from its own image at the small basis size, the map settles again
        under all of the surface's constraints; the images of the samples follow it.

        Measured with 20 (100 landmarks; exact errors on the evaluation cases, heat-method
        errors elsewhere), within 0.025 / 0.05 and the mean error:

        - evaluation cases: 76.6 -> 79.7%, 96.1 -> 95.6%, 0.0176 -> 0.0162; but TOSCA-5k within
          0.05 97.0 -> 96.2% (the centaurs get landmarks near the midline on the other side),
          Sumner horse 94.5 -> 92.5%, and the least confident tenth catches 48% of the
          landmarks beyond 0.05 instead of 53%;
        - 44 other TOSCA pairs: 71.6 -> 73.2%, 92.8 -> 93.4%, 0.0214 -> 0.0204;
        - Sumner cat and lion poses 04-07: 44.1 -> 46.3%, 71.8 -> 73.3%, 0.042 -> 0.038 (max
          0.63 -> 0.23).

        So it is not the default: the bars are met within 0.05, where it does not help. It costs
        0.3-0.5 s per 5k target.

        A far pose (``far``: its map distorts the probes more than ``Params.wks_distortion``) gets
        it from ``Params.far_vertex_refine_k`` (20): no evaluation case is that far. Measured
        (2026-12-25, 100 landmarks, exact errors, strict within 0.05 / 0.10, mean, max): Sumner
        cat and lion poses 04-07 mapped directly 70.2 / 91.2%, 0.0428, 0.63 -> 70.5 / 91.1%,
        0.0407, 0.24 (landmarks beyond 0.2: 15 -> 7); the same poses as one batch (routes and
        second opinions) 73.0 / 93.6%, 0.043 -> 74.0 / 93.8%, 0.042; the 22 TOSCA pairs from
        cat1, centaur1, dog1 and horse10 89.9 / 98.2%, 0.0232, 0.42 -> 90.4 / 98.3%, 0.0229, 0.32
        (answers changed on cat6, dog2 and dog6 alone: 69 / 77 / 73 -> 72 / 79 / 78% within
        0.05). About 1 s more on such a target.
        """
        s, t, p = self.source, self.target, self.params
        k, k0 = C.shape[0], p.vertex_refine_k or (p.far_vertex_refine_k if far else 0)
        if k0 <= 0 or k0 + p.zoomout_step > k:
            return C, refined
        every = refinement_samples(s, len(s.V))
        fits = vertex_fits(s, p.spectral_k)
        Bs, Bt = s.basis[every], t.basis[tsamp]
        start = NearestRows(Bt[:, :k] @ C.T)(Bs[:, :k])
        start = NearestRows(Bt[:, :k0] @ fits.fit(k0, Bt[start, :k0]).T)(Bs[:, :k0])
        C2, _ = zoomout(Bs, Bt, start, k0 + p.zoomout_step, k, p.zoomout_step,
                        neighbours=spatial_neighbours(t, tsamp, p.zoomout_neighbours),
                        weights=s.vertex_area[every], source_fit=fits)
        refined2 = NearestRows(Bt[:, :k] @ C2.T)(s.basis[src.samples, :k])
        return C2, refined2

    def _finalists(self, candidates: list, tsamp_c: np.ndarray) -> list:
        """The coarse maps of a far pose refined to the full basis before the choice: the
        best-scored one and up to ``Params.final_candidates - 1`` others scored within
        ``Params.final_margin`` of it whose maps differ from those already taken (their images of
        the source samples lie farther than ``Params.final_separation`` apart on average)."""
        t, p = self.target, self.params
        ranked = sorted(candidates, key=lambda c: c[0])
        kept = ranked[:1]
        for cand in ranked[1:]:
            if len(kept) >= p.final_candidates or cand[0] > ranked[0][0] * (1.0 + p.final_margin):
                break
            images = t.V[tsamp_c[cand[2]]]
            if all(np.mean(np.linalg.norm(images - t.V[tsamp_c[k[2]]], axis=1)) > p.final_separation * t.scale
                   for k in kept):
                kept.append(cand)
        return kept

    def _least_distortion(self, src: SourceAnchors, tsamp_c: np.ndarray, candidates: list) -> tuple:
        """The candidate whose map distorts the probes least, or, among those within
        ``Params.descriptor_margin`` of it, the one whose map keeps the wave kernel signature
        best when it keeps it by ``Params.descriptor_tie_break`` (a share) better.

        Near-tied maps can differ where it matters. On a target that is not an isometry of the
        source (another individual: TOSCA cat1 -> cat2, whose true map changes the distances
        between the landmarks by 14%, more than the chosen map does), the map that distorts
        the probes least (0.1190) slid the body and sent a forepaw astray, and one at 0.1192
        did not; the descriptor tells them apart (0.121 against 0.079,
        :func:`~ltmg_core.spectral.descriptor_disagreement`). Measured (100 landmarks, exact errors): cat1 -> cat2
        59 -> 72% within 0.05, max 0.685 -> 0.105 (pyFM's map: 80%, 0.21); dog1 -> dog5 87 ->
        89%; the 34 other targets of the evaluation and of the 22 other TOSCA partners
        unchanged (a far pose chooses among its finalists as before: :meth:`_finalists`).

        The margin was the near tie's 6% (``Params.final_margin``) until 2026-12-24; 20% since.
        A target of other proportions is not an isometry either, and there the map that keeps the
        descriptor can distort the probes more than 6% beyond the least: TOSCA cat0 -> cat1
        stretched 20% along its length and thinned 15% (``benchmarks/bench_robustness.py``),
        where the chosen map (0.116) slid the body and one at 0.135 did not (the descriptor
        0.182 against 0.092), 50 -> 79% within 0.05. Measured (100 landmarks, heat-method
        errors, direct maps): the 134 pairs of TOSCA's ``test_pairs.txt`` stretched so, 81.9 ->
        82.7% (7 pairs changed: cat1 48 -> 89%, dog6 62 -> 86%, cat2 53 -> 72%, cat6 86 -> 97%,
        cat10 72 -> 78%, cat3 77 -> 82%, cat5 88 -> 86%); the stretched row of
        ``bench_robustness.py`` 88.9 -> 92.5%, max 0.35 -> 0.12. As given, the 14 evaluation
        targets the same (with the second opinions of ``ltmg evaluate``, exact errors, one leg
        changes: Sumner lion 03 97 -> 95%); the 25 Sumner poses after each family's first,
        horse 07 97 -> 98%; the 134 TOSCA pairs 89.1 -> 88.8%, from one pair, cat2 -> cat3 70
        -> 29%, where the map that keeps the descriptor better (0.087 against 0.129, its
        distortion 0.139 against 0.117) is the worse one (one more pair 82 -> 81%).
        """
        best = min(candidates, key=lambda c: c[0])
        s, t, p = self.source, self.target, self.params
        if p.descriptor_tie_break <= 0 or s.wave_kernel is None or t.wave_kernel is None or not np.isfinite(best[0]):
            return best
        ws = s.wave_kernel[src.samples]
        near = [best] + [c for c in candidates if c is not best and c[0] <= best[0] * (1.0 + p.descriptor_margin)]
        kept = [descriptor_disagreement(ws, t.wave_kernel[tsamp_c[c[2]]]) for c in near]
        i = int(np.argmin(kept))
        if kept[i] < (1.0 - p.descriptor_tie_break) * kept[0]:
            log.debug("%s: near-tied maps; the one that keeps the wave kernel signature better (%.3f against %.3f) "
                      "taken, its distortion %.4f against %.4f", t.name, kept[i], kept[0], near[i][0], best[0])
            return near[i]
        return best

    def _distortion(self, src: SourceAnchors, C: np.ndarray, n_probes: int | None = None) -> float:
        """Mean relative change of geodesic distances between probe anchors under the map C
        (the first ``n_probes`` anchors, ``Params.n_probes`` by default)."""
        n_probes = self.params.n_probes if n_probes is None else n_probes
        probes = np.arange(min(n_probes, len(src.vertices)))
        tv = map_points(self.source.basis[src.vertices[probes]], self.target.basis, C)
        return self._probe_distortion(src, probes, tv)

    def _target_fields(self, vertices: np.ndarray) -> np.ndarray:
        """Target distance fields of some vertices; candidate maps share most probe images."""
        self._solve_fields(vertices)
        out = np.empty((len(vertices), len(self.target.V)))
        for i, v in enumerate(vertices):
            out[i] = self._field_cache[int(v)]
        return out

    def _solve_fields(self, vertices: np.ndarray) -> None:
        """The target distance fields of those of ``vertices`` not cached yet, solved (and cached)."""
        missing = list(dict.fromkeys(int(v) for v in vertices if int(v) not in self._field_cache))
        if missing:  # one batch: shared with the solve helper (ltmg_core/solve_helper.py)
            self._field_cache.update(zip(missing, self.target.solver.from_vertices(missing), strict=True))

    def _probe_distortion(self, src: SourceAnchors, probes: np.ndarray, images: np.ndarray) -> float:
        d_t = self._target_fields(images)[:, images]
        d_t = 0.5 * (d_t + d_t.T)
        d_s = self.kappa * src.fields[np.ix_(probes, src.vertices[probes])]
        iu = upper_pairs(len(probes))
        return float(np.mean(np.abs(d_t[iu] - d_s[iu]) / np.maximum(d_s[iu], 1e-12)))

    def _screen(self, src: SourceAnchors, m: Matching) -> float:
        """Probe distortion of a matching's IDW coordinates alone (no refinement): a cheap first cut."""
        probes = np.arange(min(self.params.n_screen_probes, len(src.vertices)))
        return self._probe_distortion(src, probes, self._screen_images(src, m))

    def _screen_images(self, src: SourceAnchors, m: Matching) -> np.ndarray:
        """Target vertices of the first ``Params.n_screen_probes`` probe anchors by a matching's
        IDW coordinates (cached), (n_screen_probes,) int."""
        s_nodes, t_nodes = m.pairs()
        key = _node_key(s_nodes, t_nodes)
        if key not in self._screen_cache:
            corrected = self.corrected_fields(s_nodes, t_nodes)
            probes = np.arange(min(self.params.n_screen_probes, len(src.vertices)))
            coords = self.kappa * s_nodes_fields(self.source, s_nodes, src.vertices[probes])
            # For a dozen probes one product (|x|^2 - 2 x.c per vertex) is 3-7x cheaper than a k-d tree.
            self._screen_cache[key] = nearest_columns(coords, corrected)
        return self._screen_cache[key]

    def _prefetch_screens(self, src: SourceAnchors, matchings: Sequence[Matching]) -> None:
        """The probe images of several matchings' screens solved in one batch of heat solves
        (a dozen sources at a time cost twice as much per source, :mod:`ltmg_core.heat`); the
        same fields, and the same screens, as one by one."""
        images = [self._screen_images(src, m) for m in matchings]
        if images:
            self._solve_fields(np.concatenate(images))


def _node_key(s_nodes: np.ndarray, t_nodes: np.ndarray) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """A matching's node pairs as a dictionary key."""
    return tuple(map(int, s_nodes)), tuple(map(int, t_nodes))


@functools.lru_cache(maxsize=64)
def upper_pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(k, 1)``, made once per size (read-only)."""
    iu = np.triu_indices(k, 1)
    for a in iu:
        a.flags.writeable = False
    return iu


def candidate_matchings(matchings: list[Matching], screen, target_weights: np.ndarray,
                        params: Params, further: Sequence[Matching] = (), prefetch=None) -> list[Matching]:
    """The matchings of the full graph that start a refinement (see :meth:`~ltmg_core.transfer.TargetSession.anchors`).

    Parameters
    ----------
    matchings : list of Matching
        Best-scored first.
    screen : callable
        Matching -> probe distortion of its IDW coordinates (lower is better).
    target_weights : (K, K) float
        Distances between the target's feature points, relative to sqrt(area).
    params : Params
    further : sequence of Matching
        The next best-scored matchings, considered only as other hypotheses (screened only when
        they are one).
    prefetch : callable, optional
        Called once with the matchings that are screened in any case, before their screens (to
        prepare them together).

    Returns
    -------
    list of Matching
        The best-scored ones, the best-screened among the others, and then the best-scored that
        are other hypotheses: the kept matchings are often variations of one assignment, and when
        a feature point goes to the wrong end of the body in every one of those, the right map
        would never be tried (measured on dog0 -> dog10 with 0.2% noise, when the right matching
        was among the kept ones: 61% -> 98% within 0.05).
    """
    p = params
    if len(matchings) <= p.max_candidate_maps:
        return list(matchings)
    top = matchings[: p.max_candidate_maps - p.screened_maps]
    if prefetch is not None:
        prefetch(matchings[len(top):])
    screened = sorted(((screen(m), i) for i, m in enumerate(matchings[len(top):], start=len(top))))
    chosen = top + [matchings[i] for _, i in screened[: p.screened_maps]]
    values = {i: v for v, i in screened}
    # Other hypotheses whose IDW coordinates already distort the probes much more than the
    # best-screened matching are not worth their coarse maps.
    limit = p.distinct_screen_factor * screened[0][0]
    for i, m in enumerate([*matchings, *further]):
        if len(chosen) >= p.max_candidate_maps + p.distinct_maps:
            break
        if i < len(top) or not all(hypothesis_gap(m, c, target_weights) > p.distinct_separation for c in chosen):
            continue
        if (values[i] if i in values else screen(m)) <= limit:
            chosen.append(m)
    return chosen


def hypothesis_gap(a: Matching, b: Matching, target_weights: np.ndarray) -> float:
    """Largest distance between the target images that two matchings give one source feature
    point (0 when they share no matched point).

    Parameters
    ----------
    a, b : Matching
    target_weights : (K, K) float
        Distances between target feature points.
    """
    both = (a.assignment >= 0) & (b.assignment >= 0)
    if not np.any(both):
        return 0.0
    return float(np.max(target_weights[a.assignment[both], b.assignment[both]]))


def s_nodes_fields(mesh: PreparedMesh, nodes: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Geodesic distances from feature points ``nodes`` to ``vertices``, (len(nodes), len(vertices))."""
    return mesh.feature_fields[np.ix_(nodes, vertices)]
