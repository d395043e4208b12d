"""The solve helper process (ltmg_core/solve_helper.py): the same fields, whoever solves them."""

import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from shapes import icosphere

from ltmg_core import geodesics, solve_helper
from ltmg_core.geodesics import GeodesicSolver
from ltmg_core.solve_helper import SolveHelper, heat_solver

pytestmark = pytest.mark.skipif(os.name != "posix", reason="the solve helper is used on POSIX systems only")


@pytest.fixture(scope="module")
def sphere():
    return icosphere(4)  # 2562 vertices


@pytest.fixture
def helper():
    h = SolveHelper()
    yield h
    h.close()


def _slow(solver, seconds=0.02):
    """Solves here, slowly, so that the helper surely gets a share of a batch."""
    def solve(v):
        time.sleep(seconds)
        return solver.compute_distance(v)
    return solve


def test_helper_fields_are_the_fields_solved_here(sphere, helper):
    V, F = sphere
    here = heat_solver(V, F)
    sources = np.arange(0, 2562, 97)  # 27 sources
    expected = [np.asarray(here.compute_distance(int(v))) for v in sources]
    # 0.2 s a source here: room for the helper to start even on a loaded machine (it is up in
    # about a second; at 0.02 s the 27 were all solved here once, with the cores busy).
    fields = helper.share("sphere", V, F, sources, _slow(here, 0.2))
    assert helper.solved_by_helper > 0, "the helper solved nothing"
    for got, want in zip(fields, expected, strict=True):
        assert np.array_equal(got, want)  # to the bit


def test_a_later_batch_gets_no_field_of_an_earlier_one(sphere, helper):
    V, F = sphere
    here = heat_solver(V, F)
    first = np.arange(0, 60)
    helper.share("sphere", V, F, first, _slow(here, 0.0))  # the helper may still be solving these
    second = np.arange(1000, 1040)
    fields = helper.share("sphere", V, F, second, _slow(here))
    for v, got in zip(second, fields, strict=True):
        assert np.array_equal(got, np.asarray(here.compute_distance(int(v))))


def test_a_dead_helper_leaves_every_field_to_this_process(sphere, helper):
    V, F = sphere
    here = heat_solver(V, F)
    helper.share("sphere", V, F, np.arange(8), _slow(here, 0.0))
    helper._process.kill()
    helper._process.wait()
    sources = np.arange(100, 120)
    fields = helper.share("sphere", V, F, sources, _slow(here, 0.0))
    for v, got in zip(sources, fields, strict=True):
        assert np.array_equal(got, np.asarray(here.compute_distance(int(v))))
    assert not helper.alive()


def test_geodesic_solver_batches_equal_single_solves(sphere, monkeypatch):
    V, F = sphere
    monkeypatch.setattr(geodesics, "BATCH_VERTICES", 0)  # potpourri3d, batches shared with the helper
    solver = GeodesicSolver(V, F)
    assert solver._batch is None
    sources = np.arange(0, 2562, 41)  # 63 sources: shared with the process's helper
    batch = solver.from_vertices(sources)
    assert solver.n_solves == len(sources)
    singles = np.array([solver.from_vertex(int(v)) for v in sources])
    assert np.array_equal(batch, singles)
    assert np.all(batch[np.arange(len(sources)), sources] == 0.0)
    monkeypatch.setenv("LTMG_SOLVE_HELPER", "0")
    assert not solve_helper.enabled()
    assert np.array_equal(solver.from_vertices(sources), singles)


def test_the_helper_does_not_run_the_callers_script(tmp_path):
    # A script without a __main__ guard: a helper started by re-running it would run it twice.
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {os.path.dirname(os.path.dirname(os.path.abspath(__file__)))!r})
        sys.path.insert(0, {os.path.dirname(os.path.abspath(__file__))!r})
        from shapes import icosphere
        from ltmg_core import geodesics, solve_helper
        from ltmg_core.geodesics import GeodesicSolver
        geodesics.BATCH_VERTICES = 0  # potpourri3d's solver, whose batches the helper shares
        V, F = icosphere(3)
        d = GeodesicSolver(V, F).from_vertices(range(40))
        helper = solve_helper._shared.helper
        print("ran", d.shape, helper is not None and helper.alive(), flush=True)
    """))
    env = {k: v for k, v in os.environ.items() if k not in ("LTMG_SOLVE_HELPER", "LTMG_STEPS_IN_PLACE")}
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["ran (40, 642) True"]
