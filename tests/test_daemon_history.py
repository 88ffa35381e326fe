"""The daemon's figure histories: a fixed ring that keeps the newest records in order."""

import numpy as np

from mikes.daemon.history import History


def test_history_keeps_the_newest_records_oldest_first_in_fixed_memory():
    h = History(4)
    buf = h._buf
    assert len(h) == 0 and h.array().shape == (0,)
    for v in range(1, 4):
        h.append(float(v))
    assert len(h) == 3 and list(h) == [1.0, 2.0, 3.0]
    for v in range(4, 11):
        h.append(v)
    assert len(h) == 4 and np.array_equal(np.array(h, dtype=float), [7.0, 8.0, 9.0, 10.0])
    assert h[-1] == 10.0 and h._buf is buf  # no reallocation
    h.clear()
    assert len(h) == 0 and list(h) == []


def test_history_of_tuples_gives_rows():
    h = History(3, 2)
    for i in range(5):
        h.append((i, 10.0 * i))
    assert np.array_equal(np.array(h, dtype=float).reshape(-1, 2),
                          [[2.0, 20.0], [3.0, 30.0], [4.0, 40.0]])
    assert list(h)[1:] == [[3.0, 30.0], [4.0, 40.0]] and h[-1][0] == 4.0
