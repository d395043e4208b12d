"""How sure an answer is, and which answers a user is asked to review (beyond the paper).

:func:`confidence_of` is the refined method's confidence (six measures of doubt, each relative
to its typical value); :func:`confidence` the published method's. The least confident
``REVIEW_SHARE`` of a target's answers are the ones the app's Review menu walks through and the
CLI's closing hint names.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# The share of the least confident answers a user is asked to review (the app's Review menu, the
# CLI's closing hint, the evaluation's measure of the confidence).
REVIEW_SHARE = 0.1


def review_count(n_answers: int, share: float = REVIEW_SHARE) -> int:
    """How many of ``n_answers`` make the least confident ``share``: rounded up, so at least one
    of any."""
    return int(np.ceil(share * n_answers))


def review_threshold(confidences: Sequence[float], share: float = REVIEW_SHARE) -> tuple[int, float]:
    """How many answers make the least confident ``share`` (:func:`review_count`) and the
    highest confidence among them (nan when there is none)."""
    values = np.sort(np.asarray(confidences, dtype=float))
    count = review_count(len(values), share)
    return count, float(values[count - 1]) if count else float("nan")


def confidence_of(residual: float, bootstrap: float, map_distortion: float, map_gap: float = 0.0,
                  round_trip: float = 0.0, local_distortion: float = 0.0) -> float:
    """Confidence of a refined-method answer, in [0, 1].

    Six measures of doubt, each divided by its typical value on the evaluation sets (their
    medians, rounded; lengths in units of sqrt(area)): the localization residual (0.006), the
    bootstrap spread of the answer over subsets of its nodes (0.008), how much the chosen map
    distorts probe distances (0.06, shared by every landmark of the target), how far the answer
    lies from where the refined map sends the landmark directly (map gap, 0.009), how far from
    the landmark a map refined on its own from the target back to the source sends the answer
    (round trip, 0.010) and how much the map changes the distances among the landmark's nodes
    (local distortion, 0.04: half its median, so it weighs twice). Their sum s gives
    exp(-s / 11.5): about 0.5 for a typical landmark (median 0.52), below 0.3 for the doubtful
    ninth.

    Measured on TOSCA-5k and Sumner (1400 landmarks, exact errors): rank correlation with the
    true error 0.56, and the 10% least confident hold 29 of the 55 landmarks off by more than
    0.05 (53%). The nodes' cycle drift (how far they map back from themselves, still the
    ``drift`` diagnostic) was a seventh term, the weakest alone, and the ranking is better
    without it on every set measured: 27 of those 55 with it (rank correlation 0.567);
    heat-measured, with -> without, 25 -> 27 of 47 on the evaluation, 48 -> 49 of 106 on 20
    further partners of the TOSCA sources (0.565 -> 0.571), 115 -> 118 of 247 on 24 TOSCA pairs
    from other sources (0.519 -> 0.530). The nodes it would flag are already kept out of the
    localization (``Params.anchor_cycle_tolerance``).
    """
    terms = [residual / 0.006, bootstrap / 0.008, map_distortion / 0.06, map_gap / 0.009,
             round_trip / 0.010, local_distortion / 0.04]
    s = float(sum(x for x in terms if np.isfinite(x)))
    return float(np.clip(np.exp(-s / 11.5), 0.0, 1.0))


def confidence(residual: float, n_matched: int, n_nodes: int) -> float:
    """How sure the transfer is, in [0, 1].

    The product of how well the landmark's coordinates could be met on the target
    (exp(-residual / 0.02), the residual in units of sqrt(area)) and the share of the source's
    feature points (of its minimal graph) found on the target.
    """
    share = n_matched / max(n_nodes, 1)
    return float(np.clip(np.exp(-residual / 0.02) * share, 0.0, 1.0))
