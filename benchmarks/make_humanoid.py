"""A synthetic humanoid in several poses, with ground truth, for ``ltmg evaluate``.

The shared data has animals only; this makes a human-like family to check the engine on (two
arms, two legs and a head on a torso: five tips of similar reach, where a map can confuse arms
with legs or front with back). The body is a smooth union of capsules and ellipsoids with the
cues that tell a person's front from the back (feet and thumbs pointing forward, a nose, a chest,
buttocks), meshed by marching cubes (VTK, through pyvista) and posed by linear blend skinning of
a ten-bone skeleton. Two layouts, as in ``../shared/data``:

* ``OUT/poses/humanoid/NN.obj``: the poses of one remeshed body (one triangulation; truth:
  vertex i is vertex i), as the Sumner families.
* ``OUT/remeshed/humanoidN.off``: each pose remeshed on its own (different triangulations, as
  independently remeshed scans), ``corres/*.vts`` and ``*.sym.vts`` (the truth and its left-right
  swap: the nearest vertex to each of 5000 points of the dense posed body and to its mirror
  point) and ``test_pairs.txt``, as TOSCA-5k.

``--far`` writes two poses far from the first instead (a crouch, a high kick), as the Sumner
families' poses 04-07 are.

``--symmetric`` leaves the front/back cues out (no nose, chest, buttocks or thumbs, feet as long
behind as in front): then a
half turn about the vertical axis is an isometry that keeps the turning sense, which neither
orientation nor intrinsic distances can tell from the identity (the engine swaps the limbs).

``--fingers`` gives each hand four fingers besides the thumb (a character's hand: ten more thin
tips), meshed at a finer spacing (0.005, about 90k vertices before remeshing).

    pip install pyacvd   # the remeshing; a benchmark-only dependency, as pyfmaps
    python benchmarks/make_humanoid.py OUT [--vertices 5000] [--symmetric] [--far] [--fingers]
    ltmg evaluate OUT/poses OUT/remeshed
    python benchmarks/bench_peer.py OUT/poses OUT/remeshed
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from scipy.spatial import cKDTree

# name: (parent, joint, bone end, capsule radius or None); the upper arms' capsules start inside
# the torso (to join it), their joints at the shoulders.
BONES = {
    "spine": (None, (0, 0, 0.95), (0, 0, 1.45), None),
    "neck": ("spine", (0, 0, 1.45), (0, 0, 1.58), 0.05),
    "uarm_l": ("spine", (0.17, 0, 1.40), (0.45, 0, 1.42), 0.045),
    "farm_l": ("uarm_l", (0.45, 0, 1.42), (0.68, 0, 1.42), 0.038),
    "uarm_r": ("spine", (-0.17, 0, 1.40), (-0.45, 0, 1.42), 0.045),
    "farm_r": ("uarm_r", (-0.45, 0, 1.42), (-0.68, 0, 1.42), 0.038),
    "thigh_l": ("spine", (0.1, 0, 0.95), (0.1, 0, 0.52), 0.065),
    "shin_l": ("thigh_l", (0.1, 0, 0.52), (0.1, 0, 0.1), 0.05),
    "thigh_r": ("spine", (-0.1, 0, 0.95), (-0.1, 0, 0.52), 0.065),
    "shin_r": ("thigh_r", (-0.1, 0, 0.52), (-0.1, 0, 0.1), 0.05),
}
SHOULDER_CAPSULE_START = 0.08

# Pose name -> {bone: (axis, degrees)}: relaxed arms, a step, a raised knee, a walk.
POSES = {
    "01": {},
    "02": {"uarm_l": ((0, 1, 0), 55), "uarm_r": ((0, 1, 0), -55), "farm_l": ((0, 0, 1), 40),
           "farm_r": ((0, 0, 1), -40), "thigh_l": ((1, 0, 0), 25), "shin_l": ((1, 0, 0), -35),
           "neck": ((0, 0, 1), 25)},
    "03": {"uarm_l": ((0, 1, 0), 70), "uarm_r": ((0, 1, 0), -20), "farm_r": ((0, 0, 1), -80),
           "thigh_r": ((1, 0, 0), 45), "shin_r": ((1, 0, 0), -60), "thigh_l": ((0, 1, 0), -10),
           "spine": ((1, 0, 0), 10)},
    "04": {"uarm_l": ((0, 1, 0), 80), "uarm_r": ((0, 1, 0), -80), "thigh_l": ((1, 0, 0), -20),
           "thigh_r": ((1, 0, 0), 20), "shin_l": ((1, 0, 0), -30), "shin_r": ((1, 0, 0), -30),
           "neck": ((1, 0, 0), 20)},
}

# Far poses (--far): folded into a crouch, leaning back, the arms bent in front; a high kick
# with the arms overhead.
FAR_POSES = {
    "01": {},
    "02": {"spine": ((1, 0, 0), 35), "thigh_l": ((1, 0, 0), 95), "thigh_r": ((1, 0, 0), 95),
           "shin_l": ((1, 0, 0), -130), "shin_r": ((1, 0, 0), -130), "uarm_l": ((0, 1, 0), 75),
           "uarm_r": ((0, 1, 0), -75), "farm_l": ((0, 0, 1), 80), "farm_r": ((0, 0, 1), -80),
           "neck": ((1, 0, 0), 25)},
    "03": {"thigh_l": ((1, 0, 0), 90), "uarm_l": ((0, 1, 0), -70), "uarm_r": ((0, 1, 0), 70),
           "farm_l": ((0, 1, 0), -30), "farm_r": ((0, 1, 0), 30), "spine": ((0, 0, 1), 30)},
}


def _segment_distance(P, a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip(((P - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1)


def _ellipsoid(P, center, radii):
    """An approximate signed distance to an ellipsoid (exact on its surface's sign)."""
    q = (P - np.asarray(center, float)) / radii
    k0 = np.linalg.norm(q, axis=1)
    k1 = np.linalg.norm(q / radii, axis=1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)


def _smooth_min(a, b, k):
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1.0 - h) + a * h - k * h * (1.0 - h)


def body_distance(P: np.ndarray, symmetric: bool = False, fingers: bool = False) -> np.ndarray:
    """Signed distance (approximately) to the body's surface, negative inside; P: (n, 3).
    ``fingers``: four fingers on each hand besides the thumb (a character's hand)."""
    d = _ellipsoid(P, (0, 0, 1.22), np.array([0.17, 0.10, 0.26]))  # torso
    d = _smooth_min(d, _ellipsoid(P, (0, 0, 1.70), np.array([0.085, 0.10, 0.115])), 0.02)  # head
    if not symmetric:
        d = _smooth_min(d, _ellipsoid(P, (0, 0.035, 1.33), np.array([0.13, 0.085, 0.09])), 0.03)  # chest
        d = _smooth_min(d, _ellipsoid(P, (0, -0.03, 0.98), np.array([0.15, 0.10, 0.10])), 0.03)  # buttocks
        d = _smooth_min(d, _segment_distance(P, (0, 0.08, 1.69), (0, 0.115, 1.675)) - 0.018, 0.015)  # nose
    for name, (_, joint, end, radius) in BONES.items():
        if radius is not None:
            start = np.array(joint, float)
            if name.startswith("uarm"):
                start[0] = np.sign(start[0]) * SHOULDER_CAPSULE_START
            d = _smooth_min(d, _segment_distance(P, start, end) - radius, 0.03)
    for side in (1.0, -1.0):
        heel, toe = (-0.03, 0.16) if not symmetric else (-0.09, 0.09)
        d = _smooth_min(d, _segment_distance(P, (0.1 * side, heel, 0.05), (0.1 * side, toe, 0.035)) - 0.035, 0.03)
        d = _smooth_min(d, _ellipsoid(P, (0.74 * side, 0, 1.42), np.array([0.06, 0.022, 0.045])), 0.02)  # hand
        if not symmetric:  # thumb
            d = _smooth_min(d, _segment_distance(P, (0.72 * side, 0.03, 1.42), (0.74 * side, 0.07, 1.40)) - 0.012, 0.01)
        if fingers:
            # Index to little finger: height at the knuckle and length; each spread a little.
            knuckles, lengths = (1.448, 1.430, 1.412, 1.394), (0.075, 0.085, 0.08, 0.065)
            for k, (z, length) in enumerate(zip(knuckles, lengths, strict=True)):
                y, tip_z = 0.006 - 0.004 * k, z - 0.004 * (k - 1.5)
                finger = _segment_distance(P, (0.78 * side, y, z), ((0.78 + length) * side, y, tip_z)) - 0.0085
                d = _smooth_min(d, finger, 0.006)
    return d


def dense_body(symmetric: bool = False, spacing: float = 0.008, fingers: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The body meshed by marching cubes: (V, F), about 35k vertices at the default spacing."""
    import pyvista as pv

    lo, hi = np.array([-0.95 if fingers else -0.85, -0.2, -0.05]), np.array([0.95 if fingers else 0.85, 0.25, 1.88])
    grid = pv.ImageData(dimensions=np.ceil((hi - lo) / spacing).astype(int) + 1, spacing=(spacing,) * 3, origin=lo)
    grid["d"] = body_distance(np.asarray(grid.points), symmetric, fingers)
    surf = grid.contour([0.0], scalars="d").triangulate().clean().connectivity("largest")
    return np.asarray(surf.points, float), np.asarray(surf.faces).reshape(-1, 4)[:, 1:].astype(np.int64)


def _rotation(axis, degrees):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.radians(degrees)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def skinning_weights(V: np.ndarray, falloff: float = 0.02) -> np.ndarray:
    """(n, bones) weights: a softmax of minus the distance to each bone."""
    D = np.stack([_segment_distance(V, joint, end) for _, joint, end, _ in BONES.values()], axis=1)
    W = np.exp(-(D - D.min(axis=1, keepdims=True)) / falloff)
    return W / W.sum(axis=1, keepdims=True)


def pose(V: np.ndarray, weights: np.ndarray, angles: dict) -> np.ndarray:
    """V posed by linear blend skinning: each bone turned about its joint, after its parent."""
    world = {}
    for name, (parent, joint, _, _) in BONES.items():  # parents come first
        R = _rotation(*angles.get(name, ((1, 0, 0), 0.0)))
        j = np.asarray(joint, float)
        local = np.eye(4)
        local[:3, :3], local[:3, 3] = R, j - R @ j
        world[name] = local if parent is None else world[parent] @ local
    Vh = np.c_[V, np.ones(len(V))]
    return sum(weights[:, i:i + 1] * (Vh @ world[n].T)[:, :3] for i, n in enumerate(BONES))


def remesh(V: np.ndarray, F: np.ndarray, vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """About ``vertices`` evenly spread vertices (pyacvd's Voronoi clustering, as scans are
    remeshed: quadric simplification leaves slivers on the thin limbs), cleaned as ``ltmg`` reads
    it. The clustering can leave an edge of three faces (seen on 1 of 8 bodies; asking it for a
    few more clusters took 3 GB and then all the memory): ``ltmg evaluate`` measures such a
    target with the heat method and says so."""
    import pyacvd
    import pyvista as pv

    from ltmg_core import clean_mesh

    clus = pyacvd.Clustering(pv.PolyData(V, np.c_[np.full(len(F), 3), F].ravel()))
    clus.subdivide(2 if len(V) < 50_000 else 1)  # a denser body is fine enough for 1
    clus.cluster(vertices)
    out = clus.create_mesh()
    Vr, Fr, _ = clean_mesh(np.asarray(out.points, float), np.asarray(out.faces).reshape(-1, 4)[:, 1:], weld=True)
    return Vr, Fr


def _write_obj(path, V, F):
    with open(path, "w") as fh:
        fh.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)


def _write_off(path, V, F):
    with open(path, "w") as fh:
        fh.write(f"OFF\n{len(V)} {len(F)} 0\n")
        fh.writelines(f"{x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V)
        fh.writelines(f"3 {a} {b} {c}\n" for a, b, c in F)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--vertices", type=int, default=5000, help="vertices of each remeshed body")
    ap.add_argument("--symmetric", action="store_true", help="no front/back cues")
    ap.add_argument("--far", action="store_true", help="two poses far from the first instead of three near ones")
    ap.add_argument("--fingers", action="store_true", help="four fingers on each hand besides the thumb")
    ap.add_argument("--spacing", type=float, help="marching cubes' cell (default 0.008, 0.005 with --fingers)")
    ap.add_argument("--truth-points", type=int, default=5000)
    args = ap.parse_args(argv)
    poses = FAR_POSES if args.far else POSES
    V, F = dense_body(args.symmetric, args.spacing or (0.005 if args.fingers else 0.008), args.fingers)
    W = skinning_weights(V)
    posed = {name: pose(V, W, angles) for name, angles in poses.items()}

    # One triangulation, posed (the skinning weights of the remeshed body's own vertices).
    fam = os.path.join(args.out, "poses", "humanoid")
    os.makedirs(fam, exist_ok=True)
    Vs, Fs = remesh(V, F, args.vertices)
    Ws = skinning_weights(Vs)
    for name, angles in poses.items():
        _write_obj(os.path.join(fam, name + ".obj"), pose(Vs, Ws, angles), Fs)

    # Each pose remeshed on its own; truth through points of the dense body.
    rem = os.path.join(args.out, "remeshed")
    os.makedirs(os.path.join(rem, "corres"), exist_ok=True)
    rng = np.random.default_rng(0)
    rows = rng.choice(len(V), size=min(args.truth_points, len(V)), replace=False)
    mirror_rows = cKDTree(V).query(V[rows] * np.array([-1.0, 1.0, 1.0]))[1]  # the body is symmetric in x
    names = []
    for i, name in enumerate(poses):
        Vp, Fp = remesh(posed[name], F, args.vertices)
        mesh = f"humanoid{i}"
        names.append(mesh)
        _write_off(os.path.join(rem, mesh + ".off"), Vp, Fp)
        tree = cKDTree(Vp)
        for suffix, r in ((".vts", rows), (".sym.vts", mirror_rows)):
            np.savetxt(os.path.join(rem, "corres", mesh + suffix), tree.query(posed[name][r])[1] + 1, fmt="%d")
    with open(os.path.join(rem, "test_pairs.txt"), "w") as fh:
        fh.writelines(f"{names[0]}\t{m}\n" for m in names[1:])
    print(f"{len(poses)} poses: {fam} ({len(Vs)} vertices), {rem}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
