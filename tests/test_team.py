"""The worker team's hand-over (renderer/team.py): every share runs once, in order, and
errors, nesting, concurrent callers and sleeping workers change nothing."""

import threading
import time

import pytest

from renderer import team as tm


def test_shares_run_once_in_order_share_0_on_the_caller():
    t = tm.team(3)
    me = threading.get_ident()
    for _ in range(50):
        got = t.run(lambda k: (k, threading.get_ident()))
        assert [k for k, _ in got] == [0, 1, 2]
        assert got[0][1] == me and {got[1][1], got[2][1]}.isdisjoint({me})


def test_a_worker_error_reaches_the_caller_and_the_team_goes_on():
    t = tm.team(2)

    def fail(k):
        if k == 1:
            raise ValueError("share 1")
        return k

    with pytest.raises(ValueError, match="share 1"):
        t.run(fail)
    assert t.run(lambda k: k * 10) == [0, 10]


def test_a_share_that_runs_shares_does_them_itself():
    t = tm.team(2)
    assert t.run(lambda k: t.run(lambda j: (k, j))) == [[(0, 0), (0, 1)], [(1, 0), (1, 1)]]


def test_two_callers_at_once_both_get_their_results():
    t = tm.team(2)
    out = {}

    def caller(c):
        out[c] = [t.run(lambda k, c=c, i=i: (c, i, k)) for i in range(200)]

    threads = [threading.Thread(target=caller, args=(c,)) for c in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for c in range(2):
        assert out[c] == [[(c, i, 0), (c, i, 1)] for i in range(200)]


def test_sleeping_workers_wake_for_the_next_share():
    t = tm.team(2)
    t.run(lambda k: k)
    time.sleep(5 * tm.SPIN_S + 0.01)  # past the spin: the worker sleeps on the condition
    assert t.run(lambda k: k + 1) == [1, 2]
