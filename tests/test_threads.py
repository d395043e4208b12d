"""Steps run beside the engine's main thread (ltmg_core.threads)."""

import os
import subprocess
import sys
import textwrap

from ltmg_core.threads import usable_cores


def test_steps_beside_the_others_run_in_order_and_in_place_in_a_process_of_several():
    """InOrder runs its functions one after another (each starts when the one before has ended),
    off the caller's thread; in a --jobs worker (LTMG_STEPS_IN_PLACE=1) everything runs at once
    in the caller's thread."""
    script = textwrap.dedent("""
        import threading, time
        from ltmg_core.threads import IN_PLACE, InOrder
        log = []
        def step(name, pause):
            log.append((name, "start", threading.get_ident()))
            time.sleep(pause)
            log.append((name, "end", threading.get_ident()))
            return name
        with InOrder() as steps:
            a, b = steps.submit(step, "a", 0.05), steps.submit(step, "b", 0.0)
        assert (a.result(), b.result()) == ("a", "b")
        assert [e[:2] for e in log] == [("a", "start"), ("a", "end"), ("b", "start"), ("b", "end")], log
        here = threading.get_ident()
        assert all((e[2] == here) == IN_PLACE for e in log), log
        print("in place" if IN_PLACE else "beside")
    """)
    base = {k: v for k, v in os.environ.items() if k != "LTMG_STEPS_IN_PLACE"}
    for env, expect in (({}, "beside"), ({"LTMG_STEPS_IN_PLACE": "1"}, "in place")):
        out = subprocess.run([sys.executable, "-c", script], env={**base, **env}, capture_output=True,
                             text=True, check=True)
        assert out.stdout.strip() == expect


def test_map_beside_keeps_the_order_of_its_items_and_runs_in_place_in_a_process_of_several():
    script = textwrap.dedent("""
        import threading, time
        from ltmg_core.threads import IN_PLACE, map_beside, usable_cores
        threads = set()
        def square(x):
            threads.add(threading.get_ident())
            time.sleep(0.02 * (x % 3))  # later items may end first
            return x * x
        assert map_beside(square, range(9)) == [x * x for x in range(9)]
        assert map_beside(square, []) == []
        beside = usable_cores() > 1 and not IN_PLACE
        assert (threads != {threading.get_ident()}) == beside, threads
        print("beside" if beside else "in place")
    """)
    base = {k: v for k, v in os.environ.items() if k != "LTMG_STEPS_IN_PLACE"}
    for env in ({}, {"LTMG_STEPS_IN_PLACE": "1"}):
        out = subprocess.run([sys.executable, "-c", script], env={**base, **env}, capture_output=True,
                             text=True, check=True)
        assert out.stdout.strip() == ("beside" if not env and usable_cores() > 1 else "in place")


def test_in_halves_covers_every_row_once_beside_or_in_place():
    script = textwrap.dedent("""
        import threading
        import numpy as np
        from ltmg_core import threads
        calls = []
        def fill(a, b):
            calls.append((a, b, threading.get_ident()))
            out[a:b] += np.arange(a, b)
        for n in (1, 2 * threads.MIN_HALF_ROWS - 1, 2 * threads.MIN_HALF_ROWS, 1001):
            out = np.zeros(n, dtype=np.int64)
            calls.clear()
            threads.in_halves(fill, n)
            assert np.array_equal(out, np.arange(n)), n  # every row once
            spans = sorted((a, b) for a, b, _ in calls)
            assert spans[0][0] == 0 and spans[-1][1] == n and all(x[1] == y[0] for x, y in zip(spans, spans[1:]))
        beside = threads.usable_cores() > 1 and not threads.IN_PLACE
        assert len(calls) == (2 if beside else 1) and len({t for *_, t in calls}) == len(calls)
        def fails(a, b):
            if a:
                raise ValueError("beside")
        try:
            threads.in_halves(fails, 1000)
        except ValueError:
            print("raised", "beside" if beside else "in place")
        else:
            print("not raised", beside)
    """)
    base = {k: v for k, v in os.environ.items() if k != "LTMG_STEPS_IN_PLACE"}
    for env in ({}, {"LTMG_STEPS_IN_PLACE": "1"}):
        out = subprocess.run([sys.executable, "-c", script], env={**base, **env}, capture_output=True,
                             text=True, check=True)
        want = "raised beside" if not env and usable_cores() > 1 else "not raised False"
        assert out.stdout.strip() == want, out.stdout
