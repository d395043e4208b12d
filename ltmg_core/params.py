"""Every tunable of the engine in one frozen dataclass, with the paper's defaults.

Lengths are fractions of sqrt(surface area) of the mesh they apply to, so the same parameters
work whatever the units of the files are.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace


@dataclass(frozen=True)
class Params:
    """Parameters of the landmark transfer.

    Attributes
    ----------
    proxy_vertices : int
        Meshes with more than 1.25 times this many vertices are prepared on a simplified proxy
        of this size (see :mod:`ltmg_core.proxy`).
    hole_perimeter : float
        Holes whose rim's circle (2 pi times its mean distance from its centroid, see
        :func:`ltmg_core.holes.rim_circumference`) is at most this, relative to sqrt(area), are
        closed on the working mesh (see :mod:`ltmg_core.holes`); 0: never.
    n_isocurves : int
        Isocurves of the intrinsic wave descriptor (4.2: 16, as Tevs et al.).
    descriptor_radius : float
        Radius of the outermost isocurve, relative to sqrt(area).
    descriptor_max_samples : int
        Larger meshes are described at this many evenly spread vertices (cost flat in resolution).
    alpha : float
        Fraction of the most convex vertices kept (4.2: 0.3).
    gamma_tolerance : float
        gamma' of the cluster growing, as a fraction of the convexity range in X_gamma.
    min_cluster_area : float
        Clusters smaller than this fraction of the area are dropped as noise.
    min_prominence : float
        Clusters whose most convex vertex stands less than this above the median convexity are
        dropped (gamma is 1/4 on a plane; a sphere has no feature point).
    agd_samples : int
        Geodesic sources used to estimate the average geodesic distance (representative choice).
    epsilon : float
        epsilon of Algorithm 2 (distances tolerance of equal geodesic length).
    enclose_radius : float
        Neighbourhood N_V of Algorithm 3.
    edge_tolerance : float
        Relative edge-weight tolerance of graph matching (Appendix A's error threshold).
    edge_tolerance_abs : float
        Absolute part of the edge-weight tolerance.
    max_unmatched_fraction : float
        Partial matching: at most this fraction of the minimal graph's nodes may stay unmatched.
    max_matchings_counted : int
        countMatching (Algorithm 1) stops counting here.
    search_budget : int
        Tree nodes the matching search may expand before it returns the best found so far. Of 45
        TOSCA test pairs, most searches end within 7,000, four needed 21,000-32,000 and a dog
        with 14 feature points into one with 15 85,000 (about 1.5 us each); at 20,000 that one
        stopped early with a matching that flipped 29% of its landmarks to the mirror side.
    idw_powers : tuple of float
        Candidate power parameters p of the IDW (6.3); the best per node is refined around them.
    n_quantiles : int
        Points of the area-weighted quantile functions compared by the IDW fit.
    idw_fit_samples : int
        Target vertices (an even random subset) on which the IDW powers are fitted.
    interval : tuple of float
        The [1/2, 3/2] candidate-triangle interval of 6.3 (1).
    dense : bool
        Use the full graph as the minimal graph for every landmark (7.1, one matching per target).
    orientation : bool
        Orientation-aware matching (beyond the paper): mirror matchings are penalized and not
        counted as ambiguities.
    orientation_penalty : float
        Weight of disagreeing turning senses in the matching score.
    unmatched_penalty : float
        Cost of leaving a minimal-graph node unmatched in the matching score.
    method : str
        "paper": landmarks localized from the matched minimal graph alone (6.3), as published.
        "refined": the paper's matching and IDW coordinates initialize a dense map refined
        spectrally (ZoomOut); landmarks are then localized from their nearest nodes among the
        feature points and anchors placed by that map (see docs/architecture.md).
    shared_triangulation : bool
        A target with the source's triangulation (same vertices and faces in the same order:
        frames of one animation, meshes registered to one template) gets each landmark on the
        same face at the same barycentric coordinates, exactly, instead of being transferred
        geometrically (see :mod:`ltmg_core.shared_mesh`).
    spectral_k : int
        Laplace-Beltrami eigenvectors per mesh for the refinement.
    zoomout_start, zoomout_step : int
        Basis sizes of the ZoomOut iterations.
    zoomout_samples : int
        Source vertices the map is refined on.
    zoomout_target_samples : int
        Target vertices they may map to during the refinement (anchors then map to any vertex).
    coarse_target_samples : int
        Target samples the coarse maps (which choose between candidate matchings) may map to.
    zoomout_neighbours : int
        After the coarse stage, each sample looks for its new image only among this many target
        points around its current one (0: everywhere).
    vertex_refine_k : int
        When positive, the final map is refined once more on every source vertex, restarted
        from this basis size: more precise, not more often within 0.05, 0.3-0.5 s more per 5k
        target (0, the default: not done; see
        :meth:`~ltmg_core.map_session.MapSession._refine_on_vertices`).
    far_vertex_refine_k : int
        The same refinement for a far pose alone (a target whose map distorts the probes more
        than ``wks_distortion``), where the map slides most between its samples (0: not done).
    n_anchors : int
        Anchors spread on the source by farthest-point sampling and placed by the refined map.
    anchor_neighbors : int
        Nodes (feature points and anchors) nearest to a landmark used to localize it.
    anchor_cycle_tolerance : float
        An anchor whose image maps back farther than this from it is not used.
    feature_map_tolerance : float
        A matched feature point is not used when the refined map sends its source point farther
        than this from its target match.
    alternatives : int
        Other plausible positions returned per landmark (the mirror-side one first).
    alternative_separation : float
        Alternatives other than the mirror one lie at least this far from each other.
    bootstrap_draws : int
        Localizations from random subsets of a landmark's nodes, whose spread enters its confidence.
    coarse_k : int
        Basis size of the coarse maps that decide between the best few matchings.
    matchings_kept : int
        How many of the best-scored matchings of the full graph the refined method considers.
    n_screen_probes : int
        Probe points of the cheap screening of those matchings.
    max_candidate_maps : int
        How many matchings are tried as starts of the refinement...
    screened_maps : int
        ... of which this many are the best-screened ones, the rest the best-scored.
    distinct_maps : int
        Also tried: up to this many of the best-scored other matchings that send some feature
        point more than ``distinct_separation`` (relative to sqrt(area)) away from where each
        matching already tried sends it.
    distinct_separation : float
    distinct_screen_factor : float
        ... and whose screening distortion is at most this many times the best-screened one's.
    distinct_pool : int
        Matchings beyond ``matchings_kept`` searched for as other hypotheses only (the right one
        can rank below many variations of a wrong one).
    chain_distortion : float
        A target whose map changes probe distances more than this (relative) is also reached
        through other targets of the family (see :mod:`ltmg_core.family`).
    chain_intermediates : int
        How many of the targets with the mildest maps are tried as intermediates (0: never).
    chain_gain : float
        A route through an intermediate is taken when its worse leg distorts less than this
        fraction of the direct map's distortion.
    second_opinion : bool
        In a family of targets, every target is also reached through the other target with the
        mildest map, and each landmark keeps its most confident answer (see
        :mod:`ltmg_core.family`).
    bump_widths : tuple of float
        Widths (relative to sqrt(area)) of the geodesic bumps around matched feature points whose
        preservation gives the second initial map.
    bump_map_k : int
        Basis size of that initial functional map.
    wks_energies : int
        Energies of the wave kernel signature that, with the same bumps, gives a third initial
        map to far poses (0: never).
    wks_distortion : float
        A target is a far pose when its best map from the first two starts changes probe
        distances more than this (the evaluation poses: 0.04-0.10; far poses 0.13-0.20).
    wks_weight : float
        Norm of each of those descriptor functions (on the surface scaled to unit area) in that
        map's fit, against 0.2-0.7 for the bumps (measured on far poses: 0.4-0.65 no better than
        without, 1-5 alike).
    n_probes : int
        Anchors whose mutual geodesic distances judge the candidate maps.
    far_samples : int
        A far pose's map is refined on this many source samples (the ``zoomout_samples`` and
        more) ...
    final_candidates : int
        ... from each of this many of its coarse maps, the one that then changes the distances
        between ``n_final_probes`` probe anchors least kept: the coarse scores of different maps
        are often within a percent of each other ...
    final_margin : float
        ... and only maps scored within this share of the best one are refined ...
    final_separation : float
        ... whose images of the source samples lie this far (relative to sqrt(area), on average)
        from those of every map already taken.
    n_final_probes : int
    min_matched_features : int
        A matching of fewer feature points does not start a map: with fewer than that on either
        mesh (a smooth organ has its two ends), or no such matching, the map starts from the wave
        kernel signature alone, made to keep the turning sense (:func:`~ltmg_core.spectral.oriented_fmap`).
    descriptor_start_k, orientation_weights : tuple of int, tuple of float
        That start is tried with each basis size and each weight of the orientation term
        (relative to the descriptors'); the map with the least probe distortion is kept.
    orientation_descriptors : int
        Wave kernel energies (evenly spread) whose orientation operators it uses.
    mirror_repair : bool
        Turn back the patches that the refined map mirrors (a turned head with its ears
        exchanged), using the source's intrinsic symmetry, or the target's when the source has
        none (see :mod:`ltmg_core.symmetry`).
    mirror_agreement : float
        A sample is in a mirrored patch when less than this share of its neighbourhood keeps its
        turning sense under the map (a right map: 0.7-0.8; a mirrored head 0.1-0.25).
    mirror_neighbours : int
        Samples in that neighbourhood (of the ``zoomout_samples``).
    mirror_min_share : float
        Smallest share of the samples worth a repair.
    mirror_margin : float
        A repair is kept when the patch then keeps its turning sense within this of the rest of
        the map ...
    mirror_distortion_margin : float
        ... and the probe distortion grows by less than this share (TOSCA dog10 -> dog2, its
        front half mirrored: 0.124 -> 0.140 with the repair, which is right; the repairs that
        did not turn their patch back changed it by -6% to +71%).
    torn_stretch : float
        Neighbouring samples whose images lie more than this many times farther apart than
        they do are torn apart by the map (:func:`ltmg_core.symmetry.torn_parts`).
    torn_min_share : float
        Smallest share of the samples in a torn part worth sending to the other side.
    torn_mirror_ratio : float
        A torn part is not sent to the other side when its geodesic distances to the body fit
        where it is this many times better than they fit its mirror (on a source with a
        left-right symmetry; see :meth:`~ltmg_core.map_repair.MapRepairs._repair_torn`).
    torn_descriptor_ratio : float
        A torn part placed again from its distances to the body is kept only when its wave kernel
        signature then differs by at most this many times what it did where it was (see
        :meth:`~ltmg_core.map_repair.MapRepairs._repair_torn`).
    body_repair_gain : float
        A mirrored patch placed again from its distances to the body is kept only when they then
        misfit by at least this share less than before (see
        :meth:`~ltmg_core.map_repair.MapRepairs._repair_mirrored`).
    descriptor_tie_break : float
        Of the maps whose distortion is within ``descriptor_margin`` of the least, one whose wave
        kernel disagreement is this share below that map's wins (0: never; see
        :meth:`~ltmg_core.map_session.MapSession._least_distortion`).
    descriptor_margin : float
        How much more than the least a map may distort the probes and still be taken for
        keeping the wave kernel signature better (a share of the least).
    symmetry_distortion : float
        The source has a left-right symmetry when its map to its mirror copy changes probe
        distances by at most this (TOSCA rest poses 0.007-0.008, posed shapes 0.01-0.1) ...
    symmetry_mirrored_share : float
        ... and mirrors a patch of at most this share of the surface (good symmetries: 0-0.09;
        wrong ones up to 0.28).
    """

    proxy_vertices: int = 12_000
    hole_perimeter: float = 0.5
    n_isocurves: int = 16
    descriptor_radius: float = 0.2
    descriptor_max_samples: int = 1000
    alpha: float = 0.3
    gamma_tolerance: float = 0.7
    min_cluster_area: float = 0.002
    min_prominence: float = 0.02
    agd_samples: int = 24
    epsilon: float = 0.02
    enclose_radius: float = 0.05
    edge_tolerance: float = 0.25
    edge_tolerance_abs: float = 0.02
    max_unmatched_fraction: float = 0.5
    max_matchings_counted: int = 64
    search_budget: int = 200_000
    idw_powers: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0)
    n_quantiles: int = 64
    idw_fit_samples: int = 1500
    interval: tuple[float, float] = (0.5, 1.5)
    dense: bool = True
    orientation: bool = True
    orientation_penalty: float = 2.0
    unmatched_penalty: float = 1.2
    method: str = "refined"
    shared_triangulation: bool = True
    spectral_k: int = 100
    zoomout_start: int = 10
    zoomout_step: int = 5
    zoomout_samples: int = 1000
    zoomout_target_samples: int = 1_000_000
    zoomout_neighbours: int = 64
    vertex_refine_k: int = 0
    far_vertex_refine_k: int = 20
    coarse_target_samples: int = 2500
    n_anchors: int = 128
    anchor_neighbors: int = 8
    anchor_cycle_tolerance: float = 0.03
    feature_map_tolerance: float = 0.05
    alternatives: int = 0
    bootstrap_draws: int = 6
    alternative_separation: float = 0.05
    coarse_k: int = 30
    matchings_kept: int = 16
    n_screen_probes: int = 12
    max_candidate_maps: int = 4
    screened_maps: int = 2
    distinct_maps: int = 2
    distinct_separation: float = 0.3
    distinct_screen_factor: float = 1.5
    distinct_pool: int = 8
    chain_distortion: float = 0.12
    chain_intermediates: int = 3
    chain_gain: float = 0.8
    second_opinion: bool = True
    bump_widths: tuple[float, ...] = (0.1, 0.2, 0.4)
    bump_map_k: int = 20
    wks_energies: int = 32
    wks_distortion: float = 0.12
    wks_weight: float = 2.0
    n_probes: int = 24
    far_samples: int = 3000
    final_candidates: int = 3
    final_margin: float = 0.06
    final_separation: float = 0.01
    n_final_probes: int = 64
    min_matched_features: int = 3
    descriptor_start_k: tuple[int, ...] = (20, 30)
    orientation_weights: tuple[float, ...] = (0.3, 1.0, 3.0)
    orientation_descriptors: int = 8
    mirror_repair: bool = True
    mirror_agreement: float = 0.35
    mirror_neighbours: int = 40
    mirror_min_share: float = 0.03
    mirror_margin: float = 0.1
    mirror_distortion_margin: float = 0.25
    torn_stretch: float = 3.0
    torn_min_share: float = 0.01
    torn_mirror_ratio: float = 1.5
    torn_descriptor_ratio: float = 2.0
    body_repair_gain: float = 0.05
    descriptor_tie_break: float = 0.2
    descriptor_margin: float = 0.2
    symmetry_distortion: float = 0.05
    symmetry_mirrored_share: float = 0.1

    @classmethod
    def paper(cls, dense: bool = False, **changes) -> Params:
        """The method as published: no orientation, no refinement, minimal graphs (or the full
        graph with ``dense=True``, as in the paper's 100-landmark experiment)."""
        return cls(method="paper", orientation=False, dense=dense, **changes)

    def replace(self, **changes) -> Params:
        """A copy with some fields changed (unknown names raise TypeError)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain dict (tuples as lists) for JSON sessions."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> Params:
        """Inverse of :meth:`to_dict`; unknown keys are ignored, missing keys take defaults."""
        known = {f.name: f for f in fields(cls)}
        kw = {}
        for k, v in data.items():
            if k in known:
                kw[k] = tuple(v) if isinstance(v, list) else v
        return cls(**kw)
