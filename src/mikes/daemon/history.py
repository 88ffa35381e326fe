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
