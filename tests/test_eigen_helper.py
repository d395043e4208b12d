"""The eigenbasis helper process (ltmg_core/eigen_helper.py): the same eigenpairs, wherever they
are computed."""

import os

import numpy as np
import pytest
from shapes import icosphere

from ltmg_core import eigen_helper
from ltmg_core.eigen_helper import EigenbasisBeside, EigenHelper
from ltmg_core.spectral import laplacian_eigenbasis
from ltmg_core.threads import one_blas_thread

pytestmark = pytest.mark.skipif(os.name != "posix", reason="the helper processes are used on POSIX systems only")

K = 30


@pytest.fixture(scope="module")
def sphere():
    return icosphere(3)  # 642 vertices


@pytest.fixture
def helper():
    h = EigenHelper()
    assert h.wait_ready(60.0), "the helper did not start"
    yield h
    h.close()


def test_helper_eigenpairs_are_the_ones_computed_here(sphere, helper):
    V, F = sphere
    with one_blas_thread():
        request = helper.submit(V, F, K)
        got = helper.take(request)
        want = laplacian_eigenbasis(V, F, K)
    assert helper.answered == 1
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])  # to the bit


def test_requests_are_answered_to_their_caller_and_forgotten_ones_dropped(sphere, helper):
    V, F = sphere
    with one_blas_thread():
        first = helper.submit(V, F, K)
        second = helper.submit(V, F, 10)
        helper.forget(first)
        got = helper.take(second)
        assert got[1].shape == (len(V), 10)
        assert np.array_equal(got[1], laplacian_eigenbasis(V, F, 10)[1])
    assert helper._answers == {} and helper._waiting == set()


def test_a_failed_request_is_computed_by_the_caller(helper):
    V = np.zeros((3, 3))
    request = helper.submit(V, np.array([[0, 1, 2]]), 5)  # too few vertices: raises in the helper
    assert helper.take(request) is None and helper.alive()


def test_an_ended_helper_leaves_the_caller_to_compute_it(sphere, helper, monkeypatch):
    V, F = sphere
    monkeypatch.setattr(eigen_helper, "shared_helper", lambda: helper)
    with one_blas_thread():
        beside = EigenbasisBeside(V, F, K)
        assert beside.in_helper
        helper._process.kill()
        helper._process.wait()
        got = beside.result()
        want = laplacian_eigenbasis(V, F, K)
    assert not helper.alive()
    assert np.array_equal(got[1], want[1])


def test_the_helper_is_used_only_with_one_blas_thread_and_when_allowed(sphere, helper, monkeypatch):
    V, F = sphere
    monkeypatch.setattr(eigen_helper, "shared_helper", lambda: helper)
    monkeypatch.setattr(eigen_helper, "one_blas_thread_here", lambda: False)  # as with several BLAS threads
    beside = EigenbasisBeside(V, F, K)
    assert not beside.in_helper and beside.result()[1].shape == (len(V), K)
    monkeypatch.setenv("LTMG_EIGEN_HELPER", "0")
    assert not eigen_helper.enabled()
    monkeypatch.setenv("LTMG_EIGEN_HELPER", "1")
    monkeypatch.setattr(eigen_helper.solve_helper.threads, "IN_PLACE", True)  # an ltmg transfer --jobs worker
    assert not eigen_helper.enabled()
