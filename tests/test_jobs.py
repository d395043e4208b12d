"""The app's worker jobs (no Qt): what they hand the window is about the meshes as given."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ROOT, SAMPLE

from app.jobs import MeshData, PreparedInfo, PrepareJob, TransferBatch, TransferJob, WorkerState
from ltmg_core import Params, Progress, read_mesh
from ltmg_core.inputs import load_landmarks
from ltmg_core.transfer import TargetSession, plan_landmark


def test_jobs_on_meshes_worked_on_through_a_proxy_speak_of_the_full_meshes():
    params = Params(proxy_vertices=1500)  # the 5k-vertex sample cats go through a simplified proxy
    meshes = {}
    for name in ("cat0", "cat1"):
        V, F, _ = read_mesh(SAMPLE / f"{name}.off")
        meshes[name] = MeshData(name, name, V, F)
    state = WorkerState()
    infos = {}
    for i, name in enumerate(meshes):
        for ev in PrepareJob(meshes[name], params, i).run(state):
            if isinstance(ev, PreparedInfo):
                infos[name] = ev
    for name, info in infos.items():
        prepared, mesh = state.prepared[name], meshes[name]
        assert prepared.proxy is not None and len(prepared.V) < len(mesh.V)
        # feature points as vertices of the full mesh, at the proxy's feature points
        assert info.feature_vertices.max() < len(mesh.V)
        gap = np.linalg.norm(mesh.V[info.feature_vertices] - prepared.V[prepared.feature_vertices], axis=1)
        assert gap.max() < 0.02 * prepared.scale
    src = meshes["cat0"]
    landmarks = load_landmarks(SAMPLE / "cat0_landmarks.csv", src.V, src.F)
    items = tuple((lm.label, 7, lm.point) for lm in landmarks)
    [batch] = [ev for ev in TransferJob("cat0", "cat1", 1, params, items).run(state) if isinstance(ev, TransferBatch)]
    assert batch.error is None and len(batch.results) == len(landmarks)
    direct = TargetSession(state.prepared["cat0"], state.prepared["cat1"], params)
    for (version, res), lm in zip(batch.results, landmarks, strict=True):
        assert version == 7 and res.status == "ok"
        assert 0 <= res.point.face < len(meshes["cat1"].F)     # a face of the full target
        expected = direct.transfer(plan_landmark(state.prepared["cat0"], lm, params))
        np.testing.assert_allclose(res.point.xyz, expected.point.xyz, atol=1e-9)


def test_an_idle_worker_warms_the_source_up_so_its_first_session_needs_nothing_more_of_it():
    params = Params(proxy_vertices=1500)  # small proxies: a fast test
    meshes = {name: MeshData(name, name, *read_mesh(SAMPLE / f"{name}.off")[:2]) for name in ("cat0", "cat1")}
    state = WorkerState()
    list(PrepareJob(meshes["cat0"], params, None).run(state))  # the source
    # the localization's compiled kernels (once per worker), anchors and fits, then symmetry
    assert [key for key, _ in state.idle_work] == ["", "cat0", "cat0"]
    source = state.prepared["cat0"]
    before = set(source.cache)
    while state.run_idle_step():
        pass
    warmed = set(source.cache) - before
    assert any(k[0] == "anchors" for k in warmed) and any(k[0] == "symmetry" for k in warmed)
    solves, cached = source.solver.n_solves, set(source.cache)
    list(PrepareJob(meshes["cat1"], params, 0).run(state))  # a target queues no idle work
    assert not state.idle_work
    state.session("cat0", "cat1")  # matched, refined and anchored
    assert source.solver.n_solves == solves and set(source.cache) == cached
    # a source that is dropped takes its queued work with it (the kernels are queued only once)
    state.warm_up("cat0")
    assert [key for key, _ in state.idle_work] == ["cat0", "cat0"]
    state.forget("cat0")
    assert not state.idle_work and not state.run_idle_step()


def test_the_route_job_reports_each_leg_of_the_routes_before_computing_it():
    from app.jobs import RouteInfo, RouteJob

    # Forced (any route is taken); small proxies: a fast test.
    params = Params(proxy_vertices=1500, chain_distortion=0.0, chain_gain=10.0)
    state = WorkerState()
    for name, index in (("cat0", None), ("cat1", 0), ("cat10", 1)):
        list(PrepareJob(MeshData(name, name, *read_mesh(SAMPLE / f"{name}.off")[:2]), params, index).run(state))
    job = RouteJob("cat0", ("cat1", "cat10"), params)
    events = list(job.run(state))
    steps = [ev for ev in events if isinstance(ev, Progress) and ev.stage == "route"]
    [info] = [ev for ev in events if isinstance(ev, RouteInfo)]
    # Two legs, each reported before it is computed: from the target with the milder direct map
    # to the other (that target's route, and its second opinion), and back (the milder target's
    # second opinion).
    direct = {k: state.session("cat0", k).map_distortion for k in ("cat1", "cat10")}
    near, far = sorted(direct, key=direct.get)
    assert [ev.message for ev in steps] == [f"routes through the family: {near} -> {far} (1 of 2)",
                                            f"routes through the family: {far} -> {near} (2 of 2)"]
    assert {key: (via, opinions) for key, via, opinions in info.routes} == {near: (None, (far,)),
                                                                            far: (near, (near,))}
    # Asked again, nothing is left to compute: no step is reported.
    assert not [ev for ev in RouteJob("cat0", ("cat1", "cat10"), params).run(state)
                if isinstance(ev, Progress) and ev.stage == "route"]


def test_a_targets_direct_answers_are_computed_once_per_landmark_version_and_are_the_first_leg_through_it():
    from ltmg_core.family import most_confident, through

    params = Params(proxy_vertices=1500)  # small proxies: a fast test
    state = WorkerState()
    for name, index in (("cat0", None), ("cat1", 0), ("cat10", 1)):
        list(PrepareJob(MeshData(name, name, *read_mesh(SAMPLE / f"{name}.off")[:2]), params, index).run(state))
    V, F, _ = read_mesh(SAMPLE / "cat0.off")
    landmarks = load_landmarks(SAMPLE / "cat0_landmarks.csv", V, F)[:3]
    items = tuple((lm.label, 1, lm.point) for lm in landmarks)
    state.routes[("cat0", "cat10")] = (None, ("cat1",))  # cat10's second opinion goes through cat1
    calls = []
    for key in ("cat1", "cat10"):
        session = state.session("cat0", key)
        session.transfer_many = (lambda plans, original=session.transfer_many, key=key:
                                 calls.append((key, len(plans))) or original(plans))

    def run(target, landmarks):
        [batch] = [ev for ev in TransferJob("cat0", target, 0, params, landmarks).run(state)
                   if isinstance(ev, TransferBatch)]
        return [res for _, res in batch.results]

    run("cat1", items)
    assert calls == [("cat1", 3)]
    kept = run("cat10", items)
    assert calls == [("cat1", 3), ("cat10", 3)]  # cat1's answers reused, not computed again
    # The same answers as computed afresh: the more confident of the direct one and the one through cat1.
    source, cat1, cat10 = (state.prepared[k] for k in ("cat0", "cat1", "cat10"))
    plans = [plan_landmark(source, lm, params) for lm in landmarks]
    fresh = most_confident([TargetSession(source, cat10, params).transfer_many(plans),
                            through(cat1, cat10, TargetSession(source, cat1, params).transfer_many(plans), params,
                                    state.session("cat1", "cat10"))])
    for got, want in zip(kept, fresh, strict=True):
        np.testing.assert_allclose(got.point.xyz, want.point.xyz, atol=1e-12)
        assert got.confidence == pytest.approx(want.confidence, abs=1e-12)
    # A landmark moved (a new version) is computed again, alone, on both meshes.
    moved = ((items[0][0], 2, landmarks[1].point), *items[1:])
    run("cat10", moved)
    assert calls[2:] == [("cat1", 1), ("cat10", 1)]
    # Forgetting a mesh forgets its answers.
    state.forget("cat1")
    assert all("cat1" not in key for key in state.answers)


_WINDOW = """
import multiprocessing as mp, sys, time
sys.path.insert(0, {root!r})
from app.jobs import _worker_main

if __name__ == "__main__":
    ctx = mp.get_context("spawn")
    jobs, results, cancel = ctx.Queue(), ctx.Queue(), ctx.Value("q", 0)
    worker = ctx.Process(target=_worker_main, args=(jobs, results, cancel), daemon=True)
    worker.start()
    print(worker.pid, flush=True)
    time.sleep(600)
"""


@pytest.mark.parametrize("seconds_before", [1.0, 0.0], ids=["idle", "still-starting"])
def test_the_worker_process_ends_when_the_window_dies_without_stopping_it(tmp_path, seconds_before):
    # A window killed (or crashing in native code) never sends the worker its stop: the worker
    # must notice on its own rather than wait for jobs forever. Killed at once, the window dies
    # while the worker is still importing the engine (over a second): it must still notice.
    script = tmp_path / "window.py"
    script.write_text(_WINDOW.format(root=str(ROOT)))
    window = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        worker_pid = int(window.stdout.readline())
        time.sleep(seconds_before)
        os.kill(worker_pid, 0)  # alive while the window is
        window.send_signal(signal.SIGKILL)
        window.wait(10)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            try:
                os.kill(worker_pid, 0)
            except ProcessLookupError:
                break
            with open(f"/proc/{worker_pid}/stat") as f:  # a zombie (exited, not reaped) counts as gone
                if f.read().split(")")[-1].split()[0] == "Z":
                    break
            time.sleep(0.2)
        else:
            os.kill(worker_pid, signal.SIGKILL)
            raise AssertionError("the worker outlived its window by 15 s")
    finally:
        if window.poll() is None:
            window.kill()


def test_the_worker_runs_transfers_and_paths_before_preparations_each_in_order():
    from collections import deque

    from app.jobs import PartTransferJob, PathsJob, RouteJob, next_job
    from ltmg_core.parts import PartNumbering

    mesh = MeshData("m", "m", np.zeros((3, 3)), np.array([[0, 1, 2]]))
    p = Params()
    numbering = PartNumbering(3, 1)
    jobs = [PrepareJob(mesh, p, 0), PrepareJob(mesh, p, 1), TransferJob("s", "a", 0, p, ()),
            PathsJob("m", "graph:L1", mesh.V, mesh.F, ()), RouteJob("s", ("a", "b"), p),
            TransferJob("s", "b", 1, p, ()), PartTransferJob("s", numbering, "a", "a", numbering, 0, p, ())]
    pending = deque(jobs)
    order = [next_job(pending) for _ in jobs]
    assert [jobs.index(j) for j in order] == [2, 3, 5, 6, 0, 1, 4]


def test_a_part_transfer_pairs_parts_by_rank_and_says_when_their_sizes_are_too_close_to_tell():
    """Source and target each with two copies of a cat beside the cat (half size and 48%, areas
    within 10% of each other): a landmark on the first copy is transferred to the target's first copy,
    in the whole target's numbering, with a note to check the pairing; one on a part the target
    lacks fails with the reason."""
    from app.jobs import PartTransferJob
    from ltmg_core import SurfacePoint, clean_mesh
    from ltmg_core.parts import PartNumbering, other_parts

    def with_copies(name, scales):
        V, F, _ = read_mesh(str(SAMPLE / name))
        Vs = [V] + [s * V + [300.0 * (k + 1), 0.0, 0.0] for k, s in enumerate(scales)]
        Fs = [F + k * len(V) for k in range(len(Vs))]
        W, G, report = clean_mesh(np.vstack(Vs), np.vstack(Fs))
        return PartNumbering(len(W), len(G), tuple(other_parts((W, G), report.dropped_parts)))

    source = with_copies("cat0.off", (0.5, 0.48, 0.3))
    target = with_copies("cat10.off", (0.5, 0.48))
    assert [len(p.V) for p in source.parts] == [5000] * 3 and [len(p.V) for p in target.parts] == [5000] * 2
    part = source.parts[0]
    on_first = source.from_part(1, SurfacePoint.at_vertex(part.V, part.F, 100))
    on_third = source.from_part(3, SurfacePoint.at_vertex(source.parts[2].V, source.parts[2].F, 100))
    job = PartTransferJob("s", source, "t", "t.obj", target, 0, Params(),
                          (("a", 1, on_first), ("c", 2, on_third)))
    out = list(job.run(WorkerState()))
    # The parts' preparations report (and can be cancelled) between their stages.
    messages = [p.message for p in out if isinstance(p, Progress)]
    assert any(m.startswith("source part 1") for m in messages) and any(m.startswith("t.obj part 1") for m in messages)
    batch = out[-1]
    assert batch.parts_only and "part(s) 1 paired" in batch.note and "nearly the same size" in batch.note
    (va, a), (vc, c) = batch.results
    assert (va, a.status, vc) == (1, "ok", 2)
    assert target.part_of(a.point.face) == 1 and 0 < a.confidence <= 1
    assert c.point is None and c.status.startswith("no part of this mesh corresponds to the source's part 3")
