"""engine/scratch.py: a thread's work arrays, reused from one call to the next, and whose they
were last."""
import threading

import numpy as np

from engine import scratch


def test_an_array_is_reused_while_it_has_the_rows_and_its_owner_is_told():
    a, ours = scratch.array("t-reuse", (5, 3), owner="x")
    assert a.shape == (5, 3) and not ours
    a[:] = 7.0
    b, ours = scratch.array("t-reuse", (4, 3), owner="x")
    assert ours and b.shape == (4, 3) and np.shares_memory(a, b) and np.all(b == 7.0)
    c, ours = scratch.array("t-reuse", (4, 3), owner="y")  # another owner's now
    assert not ours and np.shares_memory(a, c)
    assert not scratch.array("t-reuse", (4, 3), owner="x")[1]
    d, ours = scratch.array("t-reuse", (6, 3), owner="x")  # more rows: a new one
    assert not ours and not np.shares_memory(a, d)
    e, _ = scratch.array("t-reuse", (6, 2))  # another trailing shape: a new one
    assert e.shape == (6, 2) and not np.shares_memory(d, e)
    assert not scratch.array("t-reuse", (6, 2))[1]  # no owner: never told it is its own


def test_big_arrays_are_not_kept_and_each_thread_has_its_own():
    rows = scratch.MAX_BYTES // 8 + 1
    big, _ = scratch.array("t-big", (rows, 1), owner="x")
    assert not scratch.array("t-big", (rows, 1), owner="x")[1]
    mine, _ = scratch.array("t-thread", (3,), owner="x")
    got = []
    t = threading.Thread(target=lambda: got.append(scratch.array("t-thread", (3,), owner="x")))
    t.start()
    t.join()
    assert not got[0][1] and not np.shares_memory(mine, got[0][0])
