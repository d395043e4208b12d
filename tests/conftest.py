"""Shared fixtures: bundled sample data, optional shared data, tiny meshes."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "resources" / "sample"
SHARED = Path(os.environ.get("LTMG_SHARED_DATA", ROOT.parent / "shared" / "data"))

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    return SAMPLE


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not (SHARED / "tosca-5k").is_dir():
        pytest.skip(f"shared evaluation data not found at {SHARED} (set LTMG_SHARED_DATA)")
    return SHARED


@pytest.fixture(scope="session")
def prepared_sample():
    """The bundled source (cat0) and one target (cat1), prepared once for the session."""
    from ltmg_core import Params, prepare_mesh, read_mesh

    params = Params()
    Vs, Fs, _ = read_mesh(SAMPLE / "cat0.off")
    Vt, Ft, _ = read_mesh(SAMPLE / "cat1.off")
    return params, prepare_mesh(Vs, Fs, params, "cat0"), prepare_mesh(Vt, Ft, params, "cat1")


def vts(name: str, sym: bool = False) -> np.ndarray:
    """0-based ground-truth vertex lists of the bundled sample."""
    return np.loadtxt(SAMPLE / "corres" / (name + (".sym.vts" if sym else ".vts")), dtype=np.int64) - 1


def shared_tosca_pair(shared_dir: Path, source_name: str, target_name: str, n: int, params):
    """A TOSCA-5k pair from the shared data: the prepared source and target, the plans of ``n``
    farthest-point landmarks among the source's ground-truth vertices, and their true target vertices."""
    from ltmg_core import Landmark, SurfacePoint, prepare_mesh, read_mesh
    from ltmg_core.evaluate import fps_landmarks
    from ltmg_core.transfer import plan_landmark

    root = shared_dir / "tosca-5k"
    vs, vt = (np.loadtxt(root / "corres" / f"{name}.vts", dtype=np.int64) - 1 for name in (source_name, target_name))
    first = {}
    for k, v in enumerate(vs):
        first.setdefault(int(v), k)
    source = prepare_mesh(*read_mesh(root / f"{source_name}.off")[:2], params, source_name)
    target = prepare_mesh(*read_mesh(root / f"{target_name}.off")[:2], params, target_name)
    verts = fps_landmarks(source.solver, np.array(sorted(first)), n)
    plans = [plan_landmark(source, Landmark(f"L{j}", SurfacePoint.at_vertex(source.V, source.F, v)), params)
             for j, v in enumerate(verts)]
    return source, target, plans, np.array([vt[first[int(v)]] for v in verts])
