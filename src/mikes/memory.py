"""Keeping the daemon's resident memory small: what the C allocators hold on to.

Measured with ``mikes bench daemon`` (RSS in the simulator, development machine):

- OpenBLAS starts one thread per core, each with its own buffers (~35 MB resident once it has
  run), for the few small matrix products the daemon does: one thread is enough (set before
  numpy is first imported, in ``mikes/__init__.py``);
- glibc gives every thread that allocates its own heap arena (the daemon has a dozen threads)
  and keeps freed pages in them: the localizer's start with many particles leaves ~70 MB
  resident that nothing uses afterwards. :func:`tune_allocator` caps the arenas before the
  threads start, :func:`trim` hands free pages back to the system (``malloc_trim``);
- glibc also raises its mmap threshold to the size of every large block freed (up to 32 MB), so
  after the start's 32 MB arrays every array below that lives in the heap and stays resident
  when freed; a fixed threshold of 8 MB keeps the localizer's per-update arrays (~6 MB at 2000
  particles) in the heap, where they are reused, and gives anything larger back at once
  (~6 MB less resident in ``mikes bench daemon``).

- the start (the map's tables, the planner's graph, the localizer's tables and its search for
  the place) frees many temporaries of a few hundred kB to a few MB between blocks it keeps:
  from the heap they leave holes that nothing reuses whole, which a trim hands back and the
  steady state's small blocks then fault in again, page by page, for minutes (the memory
  slope of a long run). Until the localizer has found the place, or weighs a global search's
  cloud (whose per-update arrays would each be mapped and faulted in anew:
  :func:`settle_allocator`, ``daemon.threads.SETTLE_ABOVE_PARTICLES``), blocks from
  ``START_MMAP_THRESHOLD_BYTES`` up are therefore mapped on their own and given back whole
  when freed. ``mikes bench daemon`` (120 s, load 7): peak 159 → 151 MB, and the
  trim at the first fix hands back 3 MB instead of 12–16. (256 kB instead of 2 MB: peak 150
  MB, but the updates while finding the place took p50 31 instead of 8 ms, each of their
  arrays mapped and faulted in anew.)

All are no-ops where the C library is not glibc.

A trim hands back every free page, also those the localizer's next update takes again: that
update then faults them in anew (a 2000-particle update's lookup took 2–6 ms instead of 0.5 in
the first call after ``malloc_trim``), so a trim every few seconds puts a slow update in the
tail each time. :class:`PeriodicTrim` trims only once the resident set has grown
``TRIM_GROWTH_MB`` beyond what it was at its first check or its last trim: in the steady state
the same pages are freed and reused and nothing is trimmed. (Its first check trimmed too, a few
seconds after the localizer's trim at the first fix: the steady state's free pages, which
the next minute faulted in again.)
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging
import resource

log = logging.getLogger(__name__)

#: glibc's mallopt parameter numbers
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8
#: at most this many malloc arenas (the main one and one shared by the threads)
ARENA_MAX = 2
#: blocks from this size up are mapped on their own and returned when freed
MMAP_THRESHOLD_BYTES = 8 * 1024 * 1024
#: the same until the localizer has found the place (the start's tables and search)
START_MMAP_THRESHOLD_BYTES = 2 * 1024 * 1024
#: after the start, free memory at the top of a heap is kept up to this much (not handed back
#: by every ``free``): the per-update arrays are taken and freed there each update
TRIM_THRESHOLD_BYTES = 2 * MMAP_THRESHOLD_BYTES


@functools.cache
def _glibc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        return libc
    except (OSError, AttributeError):  # not glibc (musl, macOS): nothing to tune
        return None


def tune_allocator(arenas: int = ARENA_MAX,
                   mmap_threshold: int = START_MMAP_THRESHOLD_BYTES) -> bool:
    """Cap glibc's malloc arenas and fix its mmap threshold, the start's (call before the map
    is loaded and the threads start); True when both took effect."""
    libc = _glibc()
    if libc is None:
        return False
    return bool(libc.mallopt(_M_ARENA_MAX, arenas)) & bool(
        libc.mallopt(_M_MMAP_THRESHOLD, mmap_threshold))


def settle_allocator(mmap_threshold: int = MMAP_THRESHOLD_BYTES,
                     trim_threshold: int = TRIM_THRESHOLD_BYTES) -> bool:
    """The start is over (the localizer found the place): the steady state's mmap threshold,
    so that the per-update arrays are reused from the heap, and a trim threshold that keeps
    them there; True when both took effect.

    (With no start-up holes to reuse, the per-update arrays come from the top of the heap, and
    glibc's default trim threshold of 128 kB gave them back at every ``free``: each update
    faulted them in anew, its own CPU p50 3.6 → 5.1 ms in ``mikes bench daemon``.)"""
    libc = _glibc()
    return libc is not None and bool(libc.mallopt(_M_MMAP_THRESHOLD, mmap_threshold)) & bool(
        libc.mallopt(_M_TRIM_THRESHOLD, trim_threshold))


def trim() -> bool:
    """Return the allocator's free pages to the system; True when some were returned."""
    libc = _glibc()
    return bool(libc is not None and libc.malloc_trim(0))


#: the resident set grows this much beyond what it was at the first check or the last trim
#: before the next one
TRIM_GROWTH_MB = 2.0


def resident_mb() -> float | None:
    """This process's resident set (MB), None where ``/proc/self/statm`` is not."""
    try:
        with open("/proc/self/statm", "rb") as f:
            pages = int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return pages * (resource.getpagesize() / (1024.0 * 1024.0))


class PeriodicTrim:
    """The daemon's periodic trim: ``step()`` trims (:func:`trim`) only when the resident set
    is ``growth_mb`` above what it was at the first step or before the last trim (always when
    it cannot be read)."""

    def __init__(self, growth_mb: float = TRIM_GROWTH_MB) -> None:
        self.growth_mb = growth_mb
        self.at_mb: float | None = None  # resident before the last trim
        self.trims = 0

    def step(self, rss_mb: float | None = None) -> bool:
        """Trim if due; True when it trimmed. ``rss_mb``: the resident set (default: read)."""
        rss = resident_mb() if rss_mb is None else rss_mb
        if rss is not None and self.at_mb is None:
            self.at_mb = rss  # the first check: what later growth is measured from
            return False
        if rss is not None and self.at_mb is not None and rss <= self.at_mb + self.growth_mb:
            return False
        self.at_mb = rss
        self.trims += 1
        trim()
        return True
