"""The refined map's repairs: parts it mirrors or tears from the body, put back (beyond the
paper), and the source's intrinsic left-right symmetry they use.

:class:`MapRepairs` is the part of :class:`~ltmg_core.map_session.MapSession` that runs once its
final map is refined: a patch whose samples reverse their turning sense is restarted on the other
side (the source's symmetry, or the target's) or where its distances to the body put it; a part
the map tears from the body (a leg sent onto the other leg) likewise. Each repair is refined
again and kept only when it passes the tests described on its method.
"""

from __future__ import annotations

import functools
import logging

import numpy as np
from scipy.spatial import cKDTree

from .map_samples import SourceAnchors, probe_count, sample_neighbourhoods, source_anchors
from .params import Params
from .prepare import PreparedMesh
from .spectral import LazyNearestRows, NearestRows, descriptor_disagreement, map_points, nearest_columns
from .symmetry import mirrored, mirrored_samples, sample_turning, torn_parts

log = logging.getLogger(__name__)


class MapRepairs:
    """The repairs of a :class:`~ltmg_core.map_session.MapSession`'s refined map (a mixin: it uses
    the session's meshes, parameters, ``kappa``, ``repaired_share`` and its ``_refine_full``,
    ``_distortion`` and ``_target_fields``)."""

    def _repair_mirrored(self, src: SourceAnchors, tsamp: np.ndarray, C: np.ndarray,
                         refined: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The refined map with its mirrored patches turned back (see :mod:`ltmg_core.symmetry`).

        Where the samples' neighbourhoods mostly reverse their turning sense (at least
        ``Params.mirror_min_share`` of the samples), each of those samples is restarted at the
        image of its mirror point (:func:`source_symmetry`), or, when the source has no clean
        symmetry, at the mirror point of its image (the target's symmetry), and the whole map
        refined again from the coarse size. The repair is kept when the patch then keeps its
        turning sense about as well as the rest of the map did (within ``Params.mirror_margin``)
        and the probe distortion grows by less than ``Params.mirror_distortion_margin``. The
        target's symmetry and the margin of 0.25 (0.1 before) changed one of 73 targets measured:
        TOSCA dog10 -> dog2 (dog10 has no clean symmetry; its map mirrored the front half), 54
        -> 86% within 0.05, its distortion 0.124 -> 0.140. Measured (100 landmarks, heat-method errors):
        TOSCA cat0 to cat6 78 -> 84% within 0.05 (its turned head had its ears exchanged, max
        error 0.23 -> 0.08), to cat9 84 -> 94%; the 22 other TOSCA partners 93.6 -> 94.4%, within
        0.10 99.2 -> 99.9%; the evaluation cases, Sumner cat and lion poses 04-07 and horse poses
        04-09 unchanged (no repair kept; the Sumner horse has no clean symmetry).

        Nor is a repair kept when the repaired map tears off (:func:`torn_parts`) more of the
        samples than the patch it moved, or than the map did before: turning a patch back
        should leave the map whole, not send a larger part of it elsewhere. TOSCA dog1 ->
        dog6, whose 9% patch turned back by the symmetry kept its turning sense (0.63, the rest
        0.70) and the distortion grew within the margin (0.119 -> 0.140), but the map then
        tore off 44% of the samples, which the torn repair sent to the other side: 73 -> 57%
        within 0.05, max 0.20 -> 0.76. Refused now; the repairs kept on the other 125 TOSCA
        pairs of ``test_pairs.txt`` beyond the evaluation's (tearing off at most 8%: dog10 ->
        dog2, whose front legs the torn repair then sends back), the evaluation cases, the
        Sumner poses 04-10 and the synthetic humanoid's far poses are the same (2026-12-24,
        100 landmarks, exact errors).

        A patch the symmetry cannot turn back (a head mirrored front to back: the left-right
        symmetry makes that a half turn) is also restarted where its geodesic distances to the
        probe anchors on the body put it (:meth:`_body_start`), under the same tests, and kept
        only if those distances then misfit by ``Params.body_repair_gain`` less than before
        (Sumner lion 02's 16% patch: 0.0449 -> 0.0446, not kept). When both restarts pass, the
        one whose patch fits the body better wins. Measured (100 landmarks, exact errors): the
        far poses of ``benchmarks/make_humanoid.py --far``, whose head was mirrored front to back,
        89.0 -> 95.3% within 0.05, max 0.22 -> 0.085; the evaluation cases, the 42 TOSCA pairs
        beyond them (where the body start never passed) and the Sumner poses 04-10 the same (it
        passed on cat 07 only: 84% within 0.05 either way); the smooth organ of
        ``tests/test_descriptor_start.py`` mapped without the orientation term, 67 -> 100% of
        its lateral landmarks on their own side.

        Parameters
        ----------
        src : SourceAnchors
        tsamp : (q,) int
            Target samples the map goes to.
        C : (k, k) float
        refined : (p,) int
            Image of each source sample (index into ``tsamp``).

        Returns
        -------
        C, refined
            The repaired map, or the ones given.
        """
        s, t, p = self.source, self.target, self.params
        if not p.mirror_repair:
            return C, refined
        patch, turning = mirrored_patch(s, t, src.samples, tsamp[refined], p)
        if patch.mean() < p.mirror_min_share or patch.all():
            return C, refined
        body_probes = functools.cache(lambda: self._body_probes(src, C, ~patch))
        torn_before = functools.cache(lambda: self._torn_parts(src, tsamp, refined)[1].mean())
        starts = (("turned back by the symmetry", False, lambda: self._mirror_start(src, tsamp, C, refined, patch)),
                  ("placed from the body", True,
                   lambda: self._body_start(src, tsamp, refined, patch, body_probes())))
        made = []  # (how, from_body, start) of the starts there are
        for how, from_body, make_start in starts:
            start = make_start()
            if start is None:
                log.debug("%s: mirrored patch of %.0f%% of the samples, not %s (no clean symmetry, or too few "
                          "probes on the body)", t.name, 100 * patch.mean(), how)
            else:
                made.append((how, from_body, start))
        refinements = self._refine_all(src, tsamp, [start for *_, start in made])  # as the refinement it repairs
        repairs = []  # (how, C, refined, its body misfit or None) of the repairs that pass
        for (how, from_body, _), (C2, refined2) in zip(made, refinements, strict=True):
            _, turning2 = mirrored_patch(s, t, src.samples, tsamp[refined2], p)
            turns_back = turning2[patch].mean() >= turning[~patch].mean() - p.mirror_margin
            if turns_back:  # and it tears off no more of the map than the patch it moved
                torn = self._torn_parts(src, tsamp, refined2)[1].mean()
                turns_back = torn <= max(patch.mean(), torn_before())
                if not turns_back:
                    log.debug("%s: %s, the map tears off %.0f%% of the samples, more than the patch: not kept",
                              t.name, how, 100 * torn)
            misfit = None
            if from_body and turns_back:  # it must fit the body better than the map did
                was, misfit = (self._body_misfit(src, tsamp, r, patch, body_probes()) for r in (refined, refined2))
                turns_back = misfit <= (1.0 - p.body_repair_gain) * was
                log.debug("%s: the patch's distances to the body misfit by %.4f, placed from the body %.4f", t.name,
                          was, misfit)
            # The distortion (heat solves) only where the turning does not refuse the repair already.
            before, after, bounded = self._repair_distortion(src, C, C2) if turns_back else (np.nan, np.nan, False)
            kept = bool(turns_back and bounded)
            log.debug("%s: mirrored patch of %.0f%% of the samples; %s it keeps %.2f of its turning "
                      "(the rest %.2f), distortion %.3f -> %.3f: %s", t.name, 100 * patch.mean(), how,
                      turning2[patch].mean(), turning[~patch].mean(), before, after, "passes" if kept else "not kept")
            if kept:
                repairs.append((how, C2, refined2, misfit))
        if not repairs:
            return C, refined
        if len(repairs) > 1:
            # Both turn the patch back; a half turn does too (a head mirrored front to back, then
            # turned left to right by the symmetry). The patch's distances to the body tell.
            misfit = [m if m is not None else self._body_misfit(src, tsamp, r, patch, body_probes())
                      for _, _, r, m in repairs]
            log.debug("%s: the patch's distances to the body misfit by %s", t.name,
                      ", ".join(f"{m:.3f} {how}" for m, (how, *_) in zip(misfit, repairs, strict=True)))
            repairs = [repairs[int(np.argmin(misfit))]]
        self.repaired_share = float(patch.mean())
        return repairs[0][1], repairs[0][2]

    def _repair_distortion(self, src: SourceAnchors, C: np.ndarray, C2: np.ndarray) -> tuple[float, float, bool]:
        """Probe distortion of a map and of its repair, and whether the repair grows it by less
        than ``Params.mirror_distortion_margin`` (the bound both repairs keep)."""
        before, after = self._distortion(src, C), self._distortion(src, C2)
        return before, after, after <= (1.0 + self.params.mirror_distortion_margin) * before

    def _mirror_start(self, src: SourceAnchors, tsamp: np.ndarray, C: np.ndarray, refined: np.ndarray,
                      which: np.ndarray, target_first: bool = False) -> np.ndarray | None:
        """The map's images of the samples with those of ``which`` (bool) sent to the other
        side: the image of their mirror point under the source's symmetry, or the mirror point
        of their image under the target's (first when ``target_first``, or when the source has
        none); None when neither mesh has one."""
        s, t, p = self.source, self.target, self.params
        start = refined.copy()
        for side in ((t, s) if target_first else (s, t)):
            symmetry = source_symmetry(side, p)
            if symmetry is None:
                continue
            if side is s:
                k = C.shape[0]
                start[which] = NearestRows(t.basis[tsamp, :k] @ C.T)(s.basis[symmetry[src.samples[which]], :k])
            else:
                _, start[which] = cKDTree(t.V[tsamp]).query(t.V[symmetry[tsamp[refined[which]]]])
            return start
        return None

    def _repair_torn(self, src: SourceAnchors, tsamp: np.ndarray, C: np.ndarray,
                     refined: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The refined map with the parts it tears from the body sent to the other side.

        A leg sent to the other leg keeps the turning sense (a cylinder maps onto a cylinder
        either way), so :meth:`_repair_mirrored` cannot see it, but the map tears it from the
        body: neighbouring samples at its root land far apart (:func:`torn_parts`). Each part of
        at least ``Params.torn_min_share`` of the samples other than the largest is restarted on
        the other side (:meth:`_mirror_start`) and the map refined again; kept when most of
        those samples then hold together with the largest part and the probe distortion grows
        by less than ``Params.mirror_distortion_margin``. Measured (100 landmarks, heat-method
        errors): TOSCA dog10 -> dog2, whose front legs were exchanged (8% of the samples, torn
        at the shoulders), 86 -> 90% within 0.05, 94 -> 99% within 0.10, max 0.91 -> 0.12, the
        distortion 0.140 -> 0.122; the evaluation cases and the other 23 TOSCA pairs from other
        sources unchanged.

        When the other side does not rejoin them (a part sent onto a part that is not its
        mirror: a far pose's tail onto a leg), the torn samples are restarted where their
        geodesic distances to the probe anchors on the body say (:meth:`_body_start`), under
        the same test. Measured (heat-method errors): Sumner cat and lion poses 04-07, within
        0.05 69.62 -> 71.75%, within 0.10 90.62 -> 91.75%, max 0.88 -> 0.63 (cat 06 68 -> 77%,
        its max 0.42 -> 0.08; lion 05, its tail and a leg exchanged, 47 -> 55%, max 0.88 ->
        0.25).

        A part is not sent to the other side when it already sits where its distances to the
        body say, not where its mirror's do (:meth:`_fits_where_it_is`): a part that only looks
        torn because it lay near the body in space on the source (a centaur's hand by its
        flank). The mirror start costs the target's own symmetry (1.4-2.7 s on a 5k target).
        Measured at every torn repair of the evaluation cases, the 22 other partners of their
        TOSCA sources, 78 TOSCA pairs from other sources and the Sumner poses 04-10 (heat
        solves, the refined maps only): the mirror start is skipped on the 8 targets whose part
        fits where it is 1.7-3.5 times better than its mirror (TOSCA centaur1-5 from centaur0 or
        centaur1, horse6 and horse7 from horse5), where it never held the part to the body;
        the repairs kept elsewhere came at ratios 1.0-1.3 (dog6 from dog1 by the mirror start,
        cat6, Sumner lion 05 and 06 from the body). Same answers.

        Placed from the body, a part is kept only if its wave kernel signature then differs by at
        most ``Params.torn_descriptor_ratio`` times what it did where it was: in a far pose the
        distances to the body change, and a part the map had right (a raised forepaw that only looks
        torn at its wrist) was sent astray. Measured (2026-12-24, 100 landmarks, exact errors,
        direct maps): refused on the five TOSCA pairs of ``test_pairs.txt`` where the body start
        was kept (the signature 3-19 times worse there): cat1 -> cat6 67 -> 69% within 0.05, max
        0.73 -> 0.42; cat1 -> cat8 66 -> 67%, 0.67 -> 0.34; cat10 -> cat3 78 -> 83%; cat3 -> cat6
        73 -> 77%, 0.70 -> 0.18; cat4 -> cat6 64 -> 71%, 0.66 -> 0.37; cat10 -> cat4 92% either
        way. Kept on Sumner cat 06 (0.97 -> 0.02) and lion 05 (0.70 -> 0.33); refused on lion 06
        (2.6 times), 80 -> 78% within 0.05, max 0.26 -> 0.25, mean 0.038 -> 0.037. The synthetic
        creature's tail sent onto a leg (a cylinder onto a cylinder, 0.094 -> 0.108) is kept.
        """
        t, p = self.target, self.params
        if not p.mirror_repair:
            return C, refined
        parts, flip = self._torn_parts(src, tsamp, refined)
        if not np.any(flip):
            return C, refined
        # The target's symmetry first: a leg sent onto the other one that was mapped right
        # (both on one side) is sent back by it, not by the source's, whose image of the mirror
        # leg is that same side.
        # The body's probes and their fields, found once for the check and the body start.
        body_probes = functools.cache(lambda: self._body_probes(src, C, parts == 0))
        starts = (("sent to the other side", False,
                   lambda: self._mirror_start(src, tsamp, C, refined, flip, target_first=True)),
                  ("placed from the body", True, lambda: self._body_start(src, tsamp, refined, flip, body_probes())))
        if self._fits_where_it_is(src, tsamp, refined, flip, body_probes):
            starts = starts[1:]
        for how, from_body, make_start in starts:
            start = make_start()
            if start is None:
                continue
            C2, refined2 = self._refine_full(src, tsamp, start)
            parts2, _ = self._torn_parts(src, tsamp, refined2)
            joined = float(np.mean(parts2[flip] == 0))
            # Placed from the body, the part must keep its shape (its descriptor) about as well as
            # where it was: in a far pose the distances to the body change, and a part the map had
            # right (a raised forepaw only looking torn at the wrist) would be sent astray.
            holds = joined >= 0.5 and (not from_body or self._keeps_descriptor(src, tsamp, refined, refined2, flip))
            before, after, bounded = self._repair_distortion(src, C, C2) if holds else (np.nan, np.nan, False)
            kept = holds and bounded
            log.debug("%s: torn parts of %.0f%% of the samples; %s %.0f%% of them hold to the body, "
                      "distortion %.3f -> %.3f: %s", t.name, 100 * flip.mean(), how, 100 * joined, before, after,
                      "kept" if kept else "not kept")
            if kept:
                self.repaired_share = max(self.repaired_share, float(flip.mean()))
                return C2, refined2
        return C, refined

    def _keeps_descriptor(self, src: SourceAnchors, tsamp: np.ndarray, refined: np.ndarray, refined2: np.ndarray,
                          which: np.ndarray) -> bool:
        """Whether the wave kernel signatures of the samples of ``which`` (bool) and of their
        images under the map ``refined2`` differ by at most ``Params.torn_descriptor_ratio`` times
        what they do under ``refined`` (:func:`~ltmg_core.spectral.descriptor_disagreement`;
        True when a mesh has none)."""
        s, t = self.source, self.target
        if s.wave_kernel is None or t.wave_kernel is None:
            return True
        ws = s.wave_kernel[src.samples[which]]
        was, now = (descriptor_disagreement(ws, t.wave_kernel[tsamp[r[which]]]) for r in (refined, refined2))
        log.debug("%s: the torn parts' wave kernel signature differs by %.3f where they are, %.3f placed from the "
                  "body", t.name, was, now)
        return now <= self.params.torn_descriptor_ratio * was

    def _torn_parts(self, src: SourceAnchors, tsamp: np.ndarray, refined: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The parts the map holds together (:func:`~ltmg_core.symmetry.torn_parts`, 0 the
        largest), (p,) int, and the samples in the others of at least ``Params.torn_min_share``
        of the samples (the torn parts), (p,) bool."""
        s, t, p = self.source, self.target, self.params
        parts = torn_parts(s.V[src.samples], t.V[tsamp[refined]], stretch=p.torn_stretch,
                           nearest=sample_neighbourhoods(s, src.samples, p))
        sizes = np.bincount(parts)
        return parts, (parts > 0) & (sizes[parts] >= p.torn_min_share * len(parts))

    def _body_probes(self, src: SourceAnchors, C: np.ndarray, body: np.ndarray) -> tuple | None:
        """The probe anchors on the body (of the first ``Params.n_final_probes`` anchors, those
        whose nearest sample is one of ``body``, bool) and the target distance fields of their
        images under C, (b,) and (b, n); None when fewer than four are on the body."""
        s, t, p = self.source, self.target, self.params
        probes = np.arange(min(p.n_final_probes, len(src.vertices)))
        on_body = body[cKDTree(s.V[src.samples]).query(s.V[src.vertices[probes]])[1]]
        probes = probes[on_body]
        if len(probes) < 4:
            return None
        return probes, self._target_fields(map_points(s.basis[src.vertices[probes]], t.basis, C))

    def _fits_where_it_is(self, src: SourceAnchors, tsamp: np.ndarray, refined: np.ndarray,
                          which: np.ndarray, body_probes) -> bool:
        """Whether the samples of ``which`` (bool) sit where their geodesic distances to the body
        probes say, ``Params.torn_mirror_ratio`` times better than the distances of their mirror
        points (the source's symmetry) do: the median over the samples of the mean difference
        between the target distances from their images and the source distances, relative to
        the mean source distance. ``body_probes()`` gives :meth:`_body_probes` (asked only when
        the source has a symmetry). False when it has none or the body too few probes."""
        s, p = self.source, self.params
        symmetry = source_symmetry(s, p)
        found = body_probes() if symmetry is not None else None
        if found is None:
            return False
        here = self._body_misfit(src, tsamp, refined, which, found)
        mirrored = self._body_misfit(src, tsamp, refined, which, found, symmetry)
        fits = mirrored >= p.torn_mirror_ratio * here
        log.debug("%s: torn parts fit where they are %.3f, their mirror %.3f%s", self.target.name, here, mirrored,
                  ": not sent to the other side" if fits else "")
        return fits

    def _body_misfit(self, src: SourceAnchors, tsamp: np.ndarray, refined: np.ndarray, which: np.ndarray,
                     found: tuple, symmetry: np.ndarray | None = None) -> float:
        """How far the images of the samples of ``which`` (bool) are from where their geodesic
        distances to the body probes (``found``, from :meth:`_body_probes`) put them: the median
        over the samples of the mean difference between the target and source distances,
        relative to the mean source distance; with ``symmetry``, the source distances of the
        samples' mirror points instead."""
        probes, fields = found
        d_t = fields[:, tsamp[refined[which]]]
        x = src.samples[which]
        d_s = self.kappa * src.fields[np.ix_(probes, x)]
        d_x = d_s if symmetry is None else self.kappa * src.fields[np.ix_(probes, np.asarray(symmetry[x]))]
        scale = np.maximum(d_s.mean(axis=0), 1e-12)
        return float(np.median(np.abs(d_t - d_x).mean(axis=0) / scale))

    def _body_start(self, src: SourceAnchors, tsamp: np.ndarray, refined: np.ndarray,
                    which: np.ndarray, found: tuple | None) -> np.ndarray | None:
        """The map's images of the samples with those of ``which`` (bool) placed by their geodesic
        coordinates to the probe anchors on the body (``found``, from :meth:`_body_probes`): each
        goes to the target sample whose distances to those anchors' images match its own best;
        None when fewer than four anchors are on the body (``found`` None)."""
        if found is None:
            return None
        probes, fields = found
        coords_s = self.kappa * src.fields[np.ix_(probes, src.samples[which])]
        start = refined.copy()
        # A scan: in the body probes' few dozen dimensions a k-d tree over the target is no faster.
        start[which] = nearest_columns(coords_s, fields[:, tsamp])
        return start


def mirrored_patch(source: PreparedMesh, target: PreparedMesh, samples: np.ndarray, images: np.ndarray,
                   params: Params) -> tuple[np.ndarray, np.ndarray]:
    """The source samples in a patch that a map mirrors (:func:`ltmg_core.symmetry.mirrored_samples`).

    Parameters
    ----------
    source, target : PreparedMesh
    samples : (p,) int
        Source vertices (the refinement samples).
    images : (p,) int
        Their target vertices under the map.
    params : Params

    Returns
    -------
    patch : (p,) bool
    turning : (p,) float
        :func:`ltmg_core.symmetry.sample_turning` of the map.
    """
    turning = sample_turning(source.V[samples], target.V[images], source.vertex_normals[samples],
                             target.vertex_normals[images])
    return mirrored_samples(turning, sample_neighbourhoods(source, samples, params), params.mirror_agreement), turning


def source_symmetry(source: PreparedMesh, params: Params) -> np.ndarray | None:
    """The source's intrinsic left-right symmetry, computed on first use and cached on it (also
    asked of a target, whose own symmetry repairs a mirrored patch when the source has none).

    It is the refined map (:meth:`~ltmg_core.map_session.MapSession.refined_map`, no anchors) from the source to its
    mirror copy (:func:`ltmg_core.symmetry.mirrored`), which keeps orientation only by
    exchanging left and right. Measured on the 34 TOSCA shapes against their mirror truth: of
    the 24 taken (distortion and mirrored patch within the bounds), 22 have a mean error of
    0.003-0.016 (95-100% within 0.05), cat7 0.036 and horse7 0.11; of the 10 refused, 4 were
    good (0.017-0.022: posed cats and a horse that distort more), the others 0.03-0.11.
    0.4-0.9 s per 5k-8k-vertex source.

    Returns
    -------
    (n,) int (a :class:`~ltmg_core.spectral.LazyNearestRows`) or None
        Vertex of the mirror image of each vertex, found when first read; None when the source
        has no clean symmetry (that map distorts probe distances more than
        ``Params.symmetry_distortion``, or mirrors a patch of more than
        ``Params.symmetry_mirrored_share`` of the surface: it is the identity there).
    """
    key = ("symmetry", params.symmetry_distortion, params.symmetry_mirrored_share)
    if key not in source.cache:
        inner = params.replace(mirror_repair=False)
        copy = mirrored(source)
        # The coarse maps decide (their distortion is the map's): none is refined further when
        # every one distorts too much, as for 22 of the 62 TOSCA-5k and Sumner meshes (most
        # Sumner horse poses).
        from .map_session import MapSession  # the symmetry is a map of its own (that module builds on this one)

        found = MapSession(source, copy, inner).refined_map(accept_below=params.symmetry_distortion)
        symmetry = None
        if found is not None and found.distortion <= params.symmetry_distortion:
            k = found.C.shape[0]
            # Read only at the samples and where a patch is repaired: searched row by row.
            candidate = LazyNearestRows(source.basis[:, :k], copy.basis[:, :k] @ found.C.T)
            samples = source_anchors(source, params, probe_count(params)).samples
            patch, _ = mirrored_patch(source, copy, samples, candidate[samples], params)
            if patch.mean() <= params.symmetry_mirrored_share:
                symmetry = candidate
        log.debug("%s: %s", source.name, "symmetric" if symmetry is not None else "no clean left-right symmetry")
        source.cache[key] = symmetry
    return source.cache[key]
