"""The next motion noise drawn ahead, off the update's path, with the random stream kept exact.

The localizer's update is timed from the scan to the published estimate, and the motion model's
normal draws (3 × N per scan) are part of it. :class:`DrawAhead` lets the daemon draw them after
the publish instead, while it waits for the next scan: it wraps the filter's generator and
delegates every call to it; :meth:`DrawAhead.ahead` draws the next ``standard_normal(shape)``
now and keeps it, together with the generator's state before the draw. The next call is then
either that draw (it gets the kept numbers: the same the generator would give it then) or any
other (the generator is first put back to the kept state, so it gives that call what it would
have given it). Every number is the one the plain generator gives, in the same order.
"""

from __future__ import annotations

import numpy as np


class DrawAhead:
    """A :class:`numpy.random.Generator` (``rng``) whose next normal draw of a known shape can
    be made ahead of time (:meth:`ahead`); otherwise the generator itself."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._ahead: tuple[tuple[int, ...], np.ndarray, dict] | None = None

    @property
    def pending(self) -> bool:
        """Whether numbers drawn ahead wait for their call."""
        return self._ahead is not None

    def ahead(self, shape: tuple[int, ...]) -> None:
        """Draw ``standard_normal(shape)`` now, for the next call that asks for it."""
        if self._ahead is not None:
            if self._ahead[0] == shape:
                return
            self._undo()
        state = self._rng.bit_generator.state
        self._ahead = (shape, self._rng.standard_normal(shape), state)

    def _undo(self) -> None:
        if self._ahead is not None:
            self._rng.bit_generator.state = self._ahead[2]
            self._ahead = None

    def standard_normal(self, size=None, *args, **kwargs):
        kept = self._ahead
        if kept is not None and not args and not kwargs and size == kept[0]:
            self._ahead = None
            return kept[1]
        self._undo()
        return self._rng.standard_normal(size, *args, **kwargs)

    def __getattr__(self, name: str):
        # (only for what the instance does not have: every other method of the generator)
        if name.startswith("__") or name in ("_rng", "_ahead"):
            raise AttributeError(name)
        self._undo()
        return getattr(self._rng, name)
