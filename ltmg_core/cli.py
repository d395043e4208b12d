"""The ``ltmg`` command line.

``ltmg transfer SOURCE LANDMARKS TARGET [TARGET ...] -o OUT.csv``
    Writes one row per target and landmark:
    ``target,label,x,y,z,face,b0,b1,b2,confidence,rank,status,part``. ``part`` is 0 for the
    mesh's largest connected part; a landmark on another part (a mandible beside a skull) is
    transferred on that part alone to each target's corresponding part, its ``face`` numbered on
    that part (:mod:`ltmg_core.parts`).
    Exit status: 0 when everything transferred; 3 when some landmarks or targets failed (their
    rows carry the reason in ``status`` and empty coordinates, the other rows are complete);
    2 for unusable input (source mesh, landmark file, options), with a one-line message.
    ``--tps FILE`` / ``--morphologika FILE`` also write the source and every target in one file
    for geometric morphometrics (missing landmarks NA). A target with the source's triangulation
    keeps each landmark on its face and barycentric coordinates (``--geometric``: transfer it).

``ltmg evaluate DATA [...]``
    Measures transfers on folders with ground truth (see :mod:`ltmg_core.evaluate`).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import pickle
import sys
import time
from dataclasses import dataclass

import numpy as np

from . import __version__
from .confidence import review_threshold
from .errors import LtmgError, MeshError
from .inputs import load_landmarks
from .landmarks_io import TRANSFER_COLUMNS, atomic_write_text, format_rows, format_specimens
from .map_samples import warm_source
from .mesh import read_mesh
from .params import Params
from .parts import (
    ambiguous_ranks,
    check_transferable,
    corresponding_parts,
    no_corresponding_part,
    other_parts,
    part_place,
    part_status,
)
from .prepare import PreparedMesh, Progress, iter_prepare, prepare_mesh
from .shared_mesh import same_triangulation
from .threads import one_blas_thread, usable_cores
from .transfer import TargetResult, TargetSession, plan_landmark, shared_triangulation_result, transfer

EXIT_OK, EXIT_USAGE, EXIT_PARTIAL = 0, 2, 3

log = logging.getLogger("ltmg")


class _UsageError(Exception):
    """Unusable input: reported in one line, exit status 2."""


@dataclass
class _Reporter:
    quiet: bool
    bar: object = None

    def start(self, total: int, desc: str):
        if self.quiet:
            return
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc, unit="mesh", file=sys.stderr, dynamic_ncols=True)

    def stage(self, text: str):
        if self.bar is not None:
            self.bar.set_postfix_str(text[:60], refresh=True)

    def advance(self):
        if self.bar is not None:
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()

    def say(self, text: str):
        if not self.quiet:
            if self.bar is not None:
                self.bar.write(text, file=sys.stderr)
            else:
                print(text, file=sys.stderr)


def _params_from(args) -> Params:
    p = Params.paper(dense=args.dense) if args.method == "paper" else Params()
    if getattr(args, "alternatives", 0):
        if args.method == "paper":
            raise _UsageError("--alternatives needs the refined method")
        p = p.replace(alternatives=args.alternatives)
    if getattr(args, "geometric", False):
        p = p.replace(shared_triangulation=False)
    if getattr(args, "no_second_opinion", False):
        p = p.replace(second_opinion=False)
    return p


def _run_prepare(gen, reporter: _Reporter) -> PreparedMesh:
    while True:
        try:
            ev = next(gen)
        except StopIteration as stop:
            return stop.value
        if isinstance(ev, Progress):
            reporter.stage(ev.message)


def transfer_rows(target_name: str, result: TargetResult, part: int = 0) -> list[dict]:
    """CSV rows of one target's result (see the module docstring for the columns): each
    landmark's answer (rank 0), then its alternatives (rank 1, 2, ...; the mirror one first).
    ``part``: the target's part they lie on (0, its largest; :mod:`ltmg_core.parts`)."""
    rows = []
    for lm in result.landmarks:
        row = {"target": target_name, "label": lm.label, "rank": lm.rank, "status": lm.status, "part": part}
        if lm.point is not None:
            row.update(_point_cells(lm.point), confidence=float(lm.confidence))
        rows.append(row)
        for k, (point, conf, _kind) in enumerate(lm.alternatives, start=1):
            rows.append({"target": target_name, "label": lm.label, "rank": k, "status": "ok",
                         **_point_cells(point), "confidence": float(conf), "part": part})
    return rows


def _point_cells(point) -> dict:
    x, y, z = point.xyz
    b0, b1, b2 = point.bary
    return dict(x=float(x), y=float(y), z=float(z), face=int(point.face), b0=float(b0), b1=float(b1),
                b2=float(b2))


def _failed_rows(target_name: str, labels, reason: str, part: int = 0) -> list[dict]:
    return [{"target": target_name, "label": lab, "rank": 0, "status": reason, "part": part} for lab in labels]


@dataclass
class _TargetOutcome:
    rows: list
    failed: bool
    messages: list
    results: list | None = None  # the direct answers, for routes through the family
    distortion: float = float("nan")
    shared: bool = False  # the source's triangulation: landmarks carried, not transferred


def _transfer_target(source: PreparedMesh, plans, labels, target_path: str, params: Params,
                     reporter: _Reporter | None = None) -> _TargetOutcome:
    """Load, prepare and transfer one target; never raises (failures become rows). The prepared
    target is kept in this process for the routes through the family (:func:`_keep`)."""
    name = os.path.basename(target_path)
    messages = []
    try:
        if reporter:
            reporter.stage(f"{name}: loading")
        Vt, Ft, trep = read_mesh(target_path)
        messages += [f"ltmg: warning: {name}: {w}" for w in trep.warnings]
        if params.shared_triangulation and same_triangulation(*source.full_mesh, Vt, Ft):
            return _carried(target_path, [p.landmark for p in plans], Vt, Ft, messages)
        gen = iter_prepare(Vt, Ft, params, name)
        target = _run_prepare(gen, reporter or _Reporter(True))
        if target.n_features == 0:
            raise LtmgError("no feature points on this mesh (a shape without tips, such as a sphere)")
        if reporter:
            reporter.stage(f"{name}: transferring")
        session = TargetSession(source, target, params)
        results = session.transfer_many(plans)
        if session.repaired_share > 0:
            messages.append(f"ltmg: note: {name}: a part of its map ({100 * session.repaired_share:.0f}% of the "
                            "surface) came out mirrored or on another part and was put back: review the "
                            "landmarks there")
        if session.descriptor_start:
            messages.append(f"ltmg: note: {name}: too few feature points to match ({source.n_features} on the source, "
                            f"{target.n_features} here): its map started from the shape's wave kernel signature "
                            "alone; review its least confident landmarks")
        _keep(_kept_key(target_path, params), target)
        rows = transfer_rows(target_path, TargetResult(index=0, name=name, landmarks=results))
        return _TargetOutcome(rows, any(r["status"] != "ok" for r in rows), messages, results,
                              session.map_distortion)
    except LtmgError as exc:
        reason = str(exc)
        messages.append(f"ltmg: {reason}" if reason.startswith(name) else f"ltmg: {name}: {reason}")
        return _TargetOutcome(_failed_rows(target_path, labels, _short(reason, name)), True, messages)
    except Exception as exc:  # a bug must not lose the other targets
        log.exception("unexpected error on %s", target_path)
        return _TargetOutcome(_failed_rows(target_path, labels, f"internal error: {exc.__class__.__name__}"), True,
                              messages)


def _carried(target_path: str, landmarks, Vt, Ft, messages: list) -> _TargetOutcome:
    """A target with the source's triangulation: every landmark kept on its face and barycentric
    coordinates (a perfect map, for the routes through the family)."""
    result = shared_triangulation_result(landmarks, Vt, Ft, name=os.path.basename(target_path))
    return _TargetOutcome(transfer_rows(target_path, result), False, messages, result.landmarks, 0.0, shared=True)


# -- parallel preparation (--jobs N): the workers start while the source is prepared; the prepared
# source and its plans then go with every target, pickled once here and unpickled once per worker --

_WORKER: dict = {}
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
                "LTMG_STEPS_IN_PLACE")


def _start_worker() -> int:
    """The first task of each worker: by the time it runs, the worker has imported the engine."""
    return os.getpid()


def _worker_target(token: str, blob: bytes, target_path: str) -> _TargetOutcome:
    w = _WORKER
    if w.get("token") != token:  # unpickled once per worker (the heat solver re-factors then)
        source, plans, labels, params = pickle.loads(blob)
        w.update(token=token, source=source, plans=plans, labels=labels, params=params)
    return _transfer_target(w["source"], w["plans"], w["labels"], target_path, w["params"])


# The last targets this process prepared are kept for the legs of the routes through the family:
# at most this many, with this many vertices in all, working and full meshes (measured: a
# prepared 7k-vertex mesh pickles to 13 MB; an 80k-vertex scan, with its 12k-vertex proxy, 28 MB).
_KEPT_MESHES, _KEPT_VERTICES = 6, 400_000
_KEPT: dict = {}  # (path, modification time, size, params) -> PreparedMesh, least recently used first


def _kept_key(path: str, params: Params) -> tuple:
    stat = os.stat(path)
    return (os.path.abspath(path), stat.st_mtime_ns, stat.st_size, params)


def _kept_size(mesh: PreparedMesh) -> int:
    return len(mesh.V) + (len(mesh.full_mesh[0]) if mesh.proxy is not None else 0)


def _keep(key, mesh: PreparedMesh) -> None:
    _KEPT.pop(key, None)
    _KEPT[key] = mesh  # dicts keep insertion order: the first entry is the least recently used
    while len(_KEPT) > 1 and (len(_KEPT) > _KEPT_MESHES or sum(map(_kept_size, _KEPT.values())) > _KEPT_VERTICES):
        _KEPT.pop(next(iter(_KEPT)))


def _kept_recency(path: str, params: Params) -> int:
    """How recently this target was kept: higher is more recent, -1 when it is not kept."""
    key = _kept_key(path, params)
    return next((i for i, k in enumerate(_KEPT) if k == key), -1)


def _prepared_for_route(path: str, params: Params) -> PreparedMesh:
    """A target prepared: kept from its transfer, or prepared again (and kept)."""
    key = _kept_key(path, params)
    mesh = _KEPT.get(key)
    if mesh is None:
        V, F, _ = read_mesh(path)
        mesh = prepare_mesh(V, F, params, os.path.basename(path))
    _keep(key, mesh)
    return mesh


def _compute_leg(params: Params, via_path: str, target_path: str, via: int, to: int, direct, first_leg):
    """One leg of a route (:func:`ltmg_core.family.measure_leg`) in this process: a ``--jobs``
    worker, or the command itself without a pool. NaN when it cannot be mapped."""
    from .family import MeasuredLeg, measure_leg

    try:
        return measure_leg(_prepared_for_route(via_path, params), _prepared_for_route(target_path, params), via, to,
                           direct, first_leg, params)
    except Exception:  # the route is not taken; the direct answers stay
        log.exception("the leg %s -> %s failed", via_path, target_path)
        return MeasuredLeg(float("nan"), None)


def _start_workers(n: int):
    """A pool of n worker processes, started now (spawned with one thread each)."""
    import concurrent.futures as cf
    import multiprocessing as mp

    pool = cf.ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"))
    with _one_thread_each():  # a worker is spawned by each submit that finds none idle
        for _ in range(n):
            pool.submit(_start_worker)
    return pool


@contextlib.contextmanager
def _one_thread_each():
    """One BLAS (and numba) thread in the processes started inside, and the engine's steps that
    would run in a thread beside the others in place (``ltmg_core.threads.IN_PLACE``): the
    processes are the parallelism (with two BLAS threads each, two workers on two cores ran 1.6x
    slower than one process)."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


#: A target file larger than this (about 15k vertices as OBJ/OFF text, where the engine works on
#: a simplified proxy) is "large" for :func:`auto_jobs`.
LARGE_TARGET_BYTES = 1_500_000


def auto_jobs(n_targets: int, cores: int | None = None, large: bool = False) -> int:
    """Processes for ``--jobs`` when it is not given: one per core (at most 8: each holds a
    prepared target) from 8 targets on, or from 4 when they are ``large`` (reading, cleaning and
    simplifying a large mesh run on one core; one process runs the rest of the engine on two).

    Measured on this 2-core machine (2026-12-24, 100 landmarks, with second opinions, one
    process against two): TOSCA cats 4 targets 9.3-10.3 / 11.8-13.4 s, 5 targets 12.0 / 13.7 s,
    6 targets 13.3-13.6 / 12.8-13.7 s, 8 targets 16.5-18.8 / 15.6-17.8 s, 10 targets 19.8-21.3 /
    16.6-21.2 s; without second opinions, 4 targets 6.6 / 7.6 s; Sumner horse (8.4k vertices) 4
    targets 12.9-14.3 / 13.9-14.1 s, 8 targets 23.7 / 25.7 s; the cats subdivided to 80k
    vertices, 2 targets 11.1 / 12.3 s, 4 targets 32.6-35.1 / 24.6-27.9 s. (Before the steps
    that run in a thread beside the others and the second opinions, two processes paid from 4
    targets on.)"""
    if cores is None:
        cores = usable_cores()
    if n_targets < (4 if large else 8) or cores < 2:
        return 1
    return min(cores, 8, n_targets)


def _run_parallel(pool, args, source: PreparedMesh, plans, labels, params, reporter) -> list[_TargetOutcome]:
    import concurrent.futures as cf
    import uuid

    warm_source(source, params)  # once here, not in every worker
    blob = pickle.dumps((source, plans, labels, params), protocol=pickle.HIGHEST_PROTOCOL)
    token = uuid.uuid4().hex
    outcomes: list[_TargetOutcome | None] = [None] * len(args.targets)
    with _one_thread_each():  # a submit may still start a worker (one that was not yet needed)
        futures = {pool.submit(_worker_target, token, blob, path): i for i, path in enumerate(args.targets)}
    for fut in cf.as_completed(futures):
        i = futures[fut]
        try:
            outcomes[i] = fut.result()
        except Exception as exc:  # a worker died
            outcomes[i] = _TargetOutcome(_failed_rows(args.targets[i], labels,
                                                      f"internal error: {exc.__class__.__name__}"), True, [])
        reporter.stage(os.path.basename(args.targets[i]))
        reporter.advance()
    return outcomes


def cmd_transfer(args) -> int:
    reporter = _Reporter(args.quiet)
    params = _params_from(args)
    for out in (args.output, args.tps, args.morphologika):
        out_dir = os.path.dirname(os.path.abspath(out)) if out else None
        if out_dir and not os.path.isdir(out_dir):
            raise _UsageError(f"{out}: the folder {out_dir} does not exist")
    if args.jobs is None:
        args.jobs = auto_jobs(len(args.targets), large=_median_file_size(args.targets) > LARGE_TARGET_BYTES)
    if args.jobs < 1:
        raise _UsageError("--jobs must be at least 1")
    try:
        Vs, Fs, rep = read_mesh(args.source)
    except MeshError as exc:
        raise _UsageError(str(exc)) from None
    for w in rep.warnings:
        reporter.say(f"ltmg: warning: {os.path.basename(args.source)}: {w}")
    parts = other_parts((Vs, Fs), rep.dropped_parts)
    try:
        landmarks = load_landmarks(args.landmarks, Vs, Fs, mesh=args.source, dropped=rep.dropped_parts, parts=parts)
    except LtmgError as exc:
        raise _UsageError(str(exc)) from None

    t0 = time.perf_counter()
    any_on_main = any(lm.part == 0 for lm in landmarks)
    pool = _start_workers(args.jobs) if args.jobs > 1 and len(args.targets) > 1 and any_on_main else None
    try:
        return _transfer_all(args, Vs, Fs, landmarks, params, pool, reporter, t0, parts)
    finally:
        _KEPT.clear()
        if pool is not None:
            pool.shutdown(cancel_futures=True)


def _median_file_size(paths) -> float:
    """The median size of the files in bytes (0 for one that cannot be read: it fails later)."""
    sizes = []
    for path in paths:
        try:
            sizes.append(os.path.getsize(path))
        except OSError:
            sizes.append(0)
    return float(np.median(sizes)) if sizes else 0.0


def _transfer_all(args, Vs, Fs, landmarks, params, pool, reporter, t0, parts=()) -> int:
    on_main = [lm for lm in landmarks if lm.part == 0]
    labels = [lm.label for lm in on_main]
    reporter.start(len(args.targets) + 1, "ltmg")
    outcomes: list[_TargetOutcome] = []
    part_rows: dict[int, list[dict]] = {}
    if on_main:
        reporter.stage("preparing the source")
        source = _run_prepare(iter_prepare(Vs, Fs, params, os.path.basename(args.source)), reporter)
    reporter.advance()
    if on_main and source.n_features == 0:
        # (a usage error, unless some targets share its triangulation or landmarks lie on other parts)
        outcomes = _featureless_source(args, source, on_main, params, reporter, fatal=len(on_main) == len(landmarks))
    try:
        if on_main and not outcomes:
            plans = [plan_landmark(source, lm, params) for lm in on_main]
            if pool is not None:
                outcomes = _run_parallel(pool, args, source, plans, labels, params, reporter)
            else:
                for target_path in args.targets:
                    outcomes.append(_transfer_target(source, plans, labels, target_path, params, reporter))
                    for m in outcomes[-1].messages:
                        reporter.say(m)
                    reporter.advance()
            if len(args.targets) > 1:
                _route_through_family(args.targets, outcomes, params, reporter, pool)
        part_rows = _transfer_parts(args, parts, landmarks, params, reporter, report_targets=not on_main)
    finally:
        rows = _in_input_order(args.targets, outcomes, part_rows, landmarks)
        atomic_write_text(args.output, format_rows(TRANSFER_COLUMNS, rows))
        _write_specimens(args, landmarks, rows)
        reporter.close()
    if args.jobs > 1:
        for o in outcomes:
            for m in o.messages:
                reporter.say(m)
    n_shared = sum(o.shared for o in outcomes)
    if n_shared:
        reporter.say(f"ltmg: {n_shared} target(s) have the source's triangulation: their landmarks stay on the "
                     "same faces at the same barycentric coordinates (exact; --geometric to transfer them)")
    for target_path, o in zip(args.targets, outcomes, strict=False):
        if o is not None and o.distortion > params.wks_distortion:
            reporter.say(f"ltmg: note: {os.path.basename(target_path)} is far in pose from the source (its map "
                         f"changes distances between probe points by {100 * o.distortion:.0f}%, under 10% for "
                         "ordinary poses): expect more errors there and review its least confident landmarks")
    failed = any(o.failed for o in outcomes) or any(r["status"] != "ok" for b in part_rows.values() for r in b)
    n_ok = sum(r["status"] == "ok" and r["rank"] == 0 for r in rows)
    n_all = sum(r["rank"] == 0 for r in rows)
    reporter.say(
        f"ltmg: {n_ok}/{n_all} landmarks transferred to {len(args.targets)} target(s) in "
        f"{time.perf_counter() - t0:.1f} s -> {args.output}"
    )
    shared = {t for t, o in zip(args.targets, outcomes, strict=False) if o is not None and o.shared}
    count, highest = review_threshold([r["confidence"] for r in rows if r["rank"] == 0 and r["status"] == "ok"
                                       and r["target"] not in shared and not r.get("carried")])
    if count:
        reporter.say(f"ltmg: review first the least confident tenth: {count} answer(s) with confidence <= "
                     f"{highest:.2f} (on the evaluation cases that tenth holds nearly half of the landmarks off "
                     "by more than 0.05 sqrt(area))")
    return EXIT_PARTIAL if failed else EXIT_OK


def _transfer_parts(args, parts, landmarks, params: Params, reporter, report_targets: bool = False
                    ) -> dict[int, list[dict]]:
    """Rows of the landmarks on the source's other parts, target by target (index), each part
    transferred on its own to the targets' corresponding parts (:mod:`ltmg_core.parts`; direct
    maps, no routes through the family). ``report_targets``: the targets' warnings and failures
    are said here (no landmark on the largest part: the main transfer did not read them)."""
    on_part: dict[int, list] = {}
    for lm in landmarks:
        if lm.part:
            on_part.setdefault(lm.part, []).append(lm)
    rows: dict[int, list[dict]] = {i: [] for i in range(len(args.targets))}
    if not on_part:
        return rows
    pairs = [_target_parts(path, parts, params, reporter if report_targets else None) for path in args.targets]
    ambiguous = ambiguous_ranks(parts)
    for rank, lms in sorted(on_part.items()):
        part = parts[rank - 1]
        labels = [lm.label for lm in lms]
        where = part_place(part)
        prepared = None
        n_done, by_size = 0, False
        for i, path in enumerate(args.targets):
            found = pairs[i]
            if isinstance(found, str):
                rows[i] += _failed_rows(path, labels, found, rank)
                continue
            paired, target_ambiguous = found
            if rank not in paired:
                rows[i] += _failed_rows(path, labels, no_corresponding_part(part), rank)
                continue
            target_part, carried = paired[rank]
            try:
                if carried:
                    result = shared_triangulation_result(lms, target_part.V, target_part.F)
                else:
                    check_transferable(part, target_part)
                    if prepared is None:
                        reporter.stage(f"part {rank}: preparing")
                        prepared = prepare_mesh(part.V, part.F, params, f"part {rank}")
                    reporter.stage(f"{os.path.basename(path)}: part {target_part.rank}")
                    result = transfer(prepared, lms, [(target_part.V, target_part.F)], params)[0]
                    by_size = by_size or rank in ambiguous or target_part.rank in target_ambiguous
                # (carried rows are exact: not among those the closing hint asks to review)
                part_rows = [dict(r, carried=carried) for r in transfer_rows(path, result, target_part.rank)]
                for r in part_rows:
                    r["status"] = part_status(r["status"], part)
                rows[i] += part_rows
                n_done += 1
            except LtmgError as exc:
                rows[i] += _failed_rows(path, labels, part_status(_short(str(exc), "source"), part), rank)
            except Exception as exc:  # a bug must not lose the other targets
                log.exception("unexpected error on %s, part %d", path, rank)
                rows[i] += _failed_rows(path, labels, f"internal error: {exc.__class__.__name__}", rank)
        if n_done:
            reporter.say(f"ltmg: {len(lms)} landmark(s) on {where}: transferred on that part alone, to the "
                         f"corresponding part of {n_done} of {len(args.targets)} target(s)"
                         + (" (parts of nearly the same size were paired by size: check that each target's is the "
                            "right one)" if by_size else ""))
        else:
            reporter.say(f"ltmg: {len(lms)} landmark(s) on {where}: no target has a part that corresponds to it")
    return rows


def _target_parts(path: str, parts, params: Params, reporter=None) -> tuple[dict, set] | str:
    """A target's parts that correspond to the source's (source rank -> (part, carried)) and its
    ranks of nearly equal size, or why it cannot be read; with ``reporter``, its warnings and
    failure are said and the progress bar advanced."""
    name = os.path.basename(path)
    try:
        Vt, Ft, trep = read_mesh(path)
    except LtmgError as exc:
        if reporter:
            reporter.say(f"ltmg: {exc}" if str(exc).startswith(name) else f"ltmg: {name}: {exc}")
            reporter.advance()
        return _short(str(exc), name)
    if reporter:
        for w in trep.warnings:
            reporter.say(f"ltmg: warning: {name}: {w}")
        reporter.advance()
    target_parts = other_parts((Vt, Ft), trep.dropped_parts)
    return corresponding_parts(parts, target_parts, params.shared_triangulation), ambiguous_ranks(target_parts)


def _in_input_order(targets, outcomes, part_rows: dict[int, list[dict]], landmarks) -> list[dict]:
    """Rows target by target (in the order given), each target's landmarks in the order of the
    landmark file, the alternatives after their answer."""
    label_at = {lm.label: i for i, lm in enumerate(landmarks)}
    out = []
    for i in range(len(targets)):
        block = (outcomes[i].rows if i < len(outcomes) and outcomes[i] is not None else []) + part_rows.get(i, [])
        out += sorted(block, key=lambda r: (label_at.get(r["label"], len(label_at)), r["rank"]))
    return out


def _featureless_source(args, source: PreparedMesh, landmarks, params: Params, reporter,
                        fatal: bool = True) -> list[_TargetOutcome]:
    """A source without feature points cannot be transferred from, but its landmarks can still be
    carried to targets with its triangulation (the instances of an organ's shape model, say):
    those are, the others fail. A usage error when no target has its triangulation (if ``fatal``:
    not when other landmarks lie on other parts of the source)."""
    reason = (f"{args.source}: no feature points on the source (a shape without tips, such as a sphere, "
              "cannot be handled by this method)")
    outcomes = []
    for path in args.targets:
        why = "no feature points on the source"
        try:
            Vt, Ft, _ = read_mesh(path)
        except LtmgError as exc:
            Vt = Ft = None
            why = _short(str(exc), os.path.basename(path))
        if Vt is not None and params.shared_triangulation and same_triangulation(*source.full_mesh, Vt, Ft):
            outcomes.append(_carried(path, landmarks, Vt, Ft, []))
        else:
            outcomes.append(_TargetOutcome(_failed_rows(path, [lm.label for lm in landmarks], why), True, []))
        reporter.advance()
    if fatal and not any(o.shared for o in outcomes):
        reporter.close()
        raise _UsageError(reason)
    reporter.say(f"ltmg: {reason}; only the targets with its triangulation get landmarks")
    return outcomes


def _write_specimens(args, landmarks, rows: list[dict]) -> None:
    """--tps / --morphologika: the source and every target in one file, landmarks in input order."""
    wanted = [(fmt, path) for fmt, path in (("tps", args.tps), ("morphologika", args.morphologika)) if path]
    if not wanted:
        return
    answers = {(r["target"], r["label"]): (r["x"], r["y"], r["z"]) for r in rows
               if r["rank"] == 0 and r["status"] == "ok"}
    specimens = [(_stem(args.source), [tuple(lm.point.xyz) for lm in landmarks])]
    specimens += [(_stem(t), [answers.get((t, lm.label)) for lm in landmarks]) for t in args.targets]
    for fmt, path in wanted:
        atomic_write_text(path, format_specimens(specimens, fmt))


def _stem(path: str) -> str:
    return os.path.splitext(os.path.basename(path))[0]


def _route_through_family(target_paths, outcomes: list[_TargetOutcome], params: Params, reporter,
                          pool=None) -> None:
    """Targets far in pose from the source reached through milder ones, and every target's second
    opinion through the mildest (:mod:`ltmg_core.family`); with a pool of workers (``--jobs``),
    the legs of the routes are computed in it."""
    from .family import legs_to_measure, reroute

    direct = [o.distortion if o.results is not None else float("nan") for o in outcomes]

    def prepared(i: int) -> PreparedMesh:
        reporter.stage(f"{os.path.basename(target_paths[i])}: routes through the family")
        return _prepared_for_route(target_paths[i], params)

    results = [o.results if o.results is not None else [] for o in outcomes]
    legs = legs_to_measure(direct, params)
    if pool and legs:
        measured = _measure_legs(pool, legs, target_paths, direct, results, params, reporter)
    else:
        # Here, the legs to the targets still kept from their transfers first: taken in target
        # order, a batch of more targets than are kept would prepare every one of them again.
        measured = {}
        for done, (m, t) in enumerate(sorted(legs, key=lambda leg: -_kept_recency(target_paths[leg[1]], params)), 1):
            reporter.stage(f"routes through the family: {done} of {len(legs)} legs")
            measured[(m, t)] = _compute_leg(params, target_paths[m], target_paths[t], m, t, direct, results[m])
    for i, (route, answers) in enumerate(reroute(results, direct, prepared, params, measured)):
        if not route.opinions:
            continue
        name = os.path.basename(target_paths[i])
        rows = transfer_rows(target_paths[i], TargetResult(index=0, name=name, landmarks=answers))
        outcomes[i] = _TargetOutcome(rows, any(r["status"] != "ok" for r in rows), outcomes[i].messages, answers,
                                     route.distortion)
        if route.via is None:
            continue
        via = os.path.basename(target_paths[route.via])
        reporter.say(f"ltmg: {name}: reached through {via} (its direct map changes distances by "
                     f"{100 * route.direct_distortion:.0f}%, the route's worse leg by {100 * route.distortion:.0f}%)")


def _measure_legs(pool, legs, target_paths, direct, results, params: Params, reporter) -> dict:
    """Every leg of the routes, one task each in the pool: ``{(via, target): MeasuredLeg}``."""
    import concurrent.futures as cf

    with _one_thread_each():
        futures = {pool.submit(_compute_leg, params, target_paths[m], target_paths[t], m, t, direct, results[m]): (m, t)
                   for m, t in legs}
    measured = {}
    for done, fut in enumerate(cf.as_completed(futures), 1):
        m, t = futures[fut]
        try:
            measured[(m, t)] = fut.result()
        except Exception:  # a worker died: reroute computes this leg here
            log.exception("the leg %s -> %s failed", target_paths[m], target_paths[t])
        reporter.stage(f"routes through the family: {done} of {len(legs)} legs")
    return measured


def _short(reason: str, name: str) -> str:
    """A status cell: the reason without the file name prefix, on one line."""
    if reason.startswith(name + ":"):
        reason = reason[len(name) + 1 :].strip()
    return " ".join(reason.split())


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ltmg", description="Landmark transfer with minimal graph: place landmarks once, get them on "
        "a whole family of meshes."
    )
    parser.add_argument("--version", action="version", version=f"ltmg {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    t = sub.add_parser("transfer", help="transfer landmarks from a source mesh to target meshes")
    t.add_argument("source", help="source mesh (.obj, .off, .ply, .stl)")
    t.add_argument("landmarks", help="landmarks on the source (.csv with label,x,y,z; .fcsv; .mrk.json; .pp; .tps)")
    t.add_argument("targets", nargs="+", help="target meshes")
    t.add_argument("-o", "--output", required=True, help="CSV file to write")
    t.add_argument("--quiet", action="store_true", help="no progress on stderr")
    t.add_argument("--method", choices=("refined", "paper"), default="refined",
                   help="'paper': the published method; 'refined' (default): with orientation and refinement")
    t.add_argument("--dense", action="store_true", help="with --method paper: one full-graph matching per target")
    t.add_argument("--alternatives", type=int, default=0, metavar="K",
                   help="also write up to K other plausible positions per landmark (rank 1..K, the mirror one first)")
    t.add_argument("--tps", metavar="FILE",
                   help="also write every mesh's landmarks to one .tps file (geomorph, MorphoJ)")
    t.add_argument("--morphologika", metavar="FILE", help="also write them to one Morphologika file")
    t.add_argument("--geometric", action="store_true",
                   help="transfer geometrically even to targets with the source's triangulation (by default "
                   "their landmarks stay on the same faces at the same barycentric coordinates)")
    t.add_argument("--no-second-opinion", action="store_true",
                   help="with several targets, do not also reach each through the one with the mildest map "
                   "(faster: one map per target instead of two; by default each landmark keeps the more "
                   "confident of the two answers)")
    t.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="prepare targets in N processes (default: one per core, up to 8, for 8 targets or more, "
                   "or 4 large ones)")
    t.set_defaults(func=cmd_transfer)

    from .evaluate import add_evaluate_parser

    add_evaluate_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR if getattr(args, "quiet", False) else logging.WARNING,
                        format="ltmg: %(levelname)s: %(message)s")
    try:
        with one_blas_thread():  # as in the --jobs workers: the same rows with any --jobs
            return args.func(args)
    except (_UsageError, LtmgError) as exc:
        print(f"ltmg: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("ltmg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
