"""Keeping the daemon's resident memory small: what the C allocators hold on to.

Measured with ``mikes bench daemon`` (RSS in the simulator, development machine):

- OpenBLAS starts one thread per core, each with its own buffers (~35 MB resident once it has
  run), for the few small matrix products the daemon does: one thread is enough (set before
  numpy is first imported, in ``mikes/__init__.py``);
- glibc gives every thread that allocates its own heap arena (the daemon has a dozen threads)
  and keeps freed pages in them: the localizer's start with many particles leaves ~70 MB
  resident that nothing uses afterwards. :func:`limit_arenas` caps the arenas before the threads
  start, :func:`trim` hands free pages back to the system (``malloc_trim``).

Both are no-ops where the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging

log = logging.getLogger(__name__)

#: glibc's mallopt parameter number for the arena count
_M_ARENA_MAX = -8
#: at most this many malloc arenas (the main one and one shared by the threads)
ARENA_MAX = 2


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


def limit_arenas(count: int = ARENA_MAX) -> bool:
    """Cap glibc's malloc arenas (call before the threads start); True when it took effect."""
    libc = _glibc()
    return bool(libc is not None and libc.mallopt(_M_ARENA_MAX, count))


def trim() -> bool:
    """Return the allocator's free pages to the system; True when some were returned."""
    libc = _glibc()
    return bool(libc is not None and libc.malloc_trim(0))
