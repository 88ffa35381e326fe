"""The daemon threads' figure histories (latencies, update times, frames) for the bench.

A preallocated numpy ring of the last ``size`` records: its memory is taken once at the start.
A ``deque(maxlen=…)`` of Python floats or tuples grows by 30–150 bytes a record until it is
full (20 000 scans: half an hour at 10 Hz), which a memory slope over a long run sees.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np


class History:
    """The last ``size`` records of ``width`` numbers each, oldest first.

    ``append`` (one writer thread) stores a number or a ``width``-sequence without allocating;
    readers get a copy (:meth:`array`, ``np.array(history)``, ``list(history)``, indexing).
    """

    def __init__(self, size: int, width: int = 1) -> None:
        self._buf = np.full((max(1, int(size)), max(1, int(width))), 0.0)  # pages touched now
        self._n = 0  # records appended since the last clear

    def append(self, record: float | Sequence[float]) -> None:
        self._buf[self._n % self._buf.shape[0]] = record
        self._n += 1

    def clear(self) -> None:
        self._n = 0

    def __len__(self) -> int:
        return min(self._n, self._buf.shape[0])

    def array(self) -> np.ndarray:
        """A copy, oldest record first: ``(len,)`` for width 1, else ``(len, width)``."""
        n, size = self._n, self._buf.shape[0]
        if n <= size:
            out = self._buf[:n].copy()
        else:
            i = n % size
            out = np.concatenate([self._buf[i:], self._buf[:i]])
        return out[:, 0] if out.shape[1] == 1 else out

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self.array()
        return out if dtype is None else out.astype(dtype)

    def __iter__(self) -> Iterator:
        return iter(self.array().tolist())

    def __getitem__(self, index):
        return self.array()[index]


#: an MCL update slower than this (wall clock) counts as slow in the bench's breakdown
SLOW_UPDATE_MS = 5.0


class UpdateTrace:
    """The localizer's per-update trace (the bench's breakdown of its wall time), in memory
    taken once: every update's (wall ms, own CPU ms, ms ready but not running, times given a
    core) in a :class:`History`; the CPU ms every other thread used meanwhile (by name) only
    summed over the updates slower than ``slow_ms`` and kept for the ``worst`` slowest.

    (A dict per update, ~1 kB, grew the daemon's resident set by ~2 MB over a 10-minute run.)
    One writer thread; readers see the figures since the last :meth:`clear`.
    """

    def __init__(self, size: int = 20000, slow_ms: float = SLOW_UPDATE_MS,
                 worst: int = 5) -> None:
        self.numbers = History(size, 4)
        self.slow_ms = float(slow_ms)
        self._keep = max(0, int(worst))
        self.clear()

    def clear(self) -> None:
        self.numbers.clear()
        self.slow = 0  # updates slower than slow_ms
        self.slow_sums = [0.0, 0.0, 0.0]  # their wall, CPU and ready-but-not-running ms
        self.slow_others: dict[str, float] = {}  # the other threads' CPU ms during them
        self.worst: list[tuple[float, float, float, dict[str, float], int]] = []

    def __len__(self) -> int:
        return len(self.numbers)

    def append(self, wall_ms: float, cpu_ms: float, runqueue_ms: float,
               others: dict[str, float], scheduled: int) -> None:
        """One update: its times, the other threads' CPU ms meanwhile, times given a core."""
        self.numbers.append((wall_ms, cpu_ms, runqueue_ms, scheduled))
        if wall_ms > self.slow_ms:
            self.slow += 1
            for i, v in enumerate((wall_ms, cpu_ms, runqueue_ms)):
                self.slow_sums[i] += v
            for name, ms in others.items():
                self.slow_others[name] = self.slow_others.get(name, 0.0) + ms
        if self._keep and (len(self.worst) < self._keep or wall_ms > self.worst[-1][0]):
            # a new list, not sorted in place: a reader may be copying the old one
            self.worst = sorted([*self.worst, (wall_ms, cpu_ms, runqueue_ms, dict(others),
                                               int(scheduled))], key=lambda t: -t[0])[:self._keep]
