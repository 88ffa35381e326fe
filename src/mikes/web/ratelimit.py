"""Per-client rate limiting of the web API's commands: a token bucket per client address.

Each client may send ``burst`` commands at once and ``rate_per_s`` a second on average; a
command beyond that is refused (429) with the time until the next one would pass. A runaway
page (or a script) cannot flood the control thread, and one client's flood does not limit
another. Pure and steppable: the caller passes the time.
"""

from __future__ import annotations

import threading

#: Above this many remembered clients, those whose bucket has refilled are forgotten.
MAX_CLIENTS = 1024


class RateLimiter:
    """Token buckets keyed by client; thread-safe (the server answers on many threads)."""

    def __init__(self, rate_per_s: float, burst: int) -> None:
        if rate_per_s <= 0 or burst < 1:
            raise ValueError("rate_per_s must be positive and burst at least 1")
        self.rate_per_s = float(rate_per_s)
        self.burst = int(burst)
        self._lock = threading.Lock()
        self._buckets: dict[str, tuple[float, float]] = {}  # client → (tokens, at time)

    def allow(self, client: str, now_s: float) -> float:
        """Take one command from ``client``'s bucket: 0.0 if it may pass, else the seconds
        until it would."""
        with self._lock:
            tokens, then = self._buckets.get(client, (float(self.burst), now_s))
            tokens = min(float(self.burst), tokens + max(0.0, now_s - then) * self.rate_per_s)
            if tokens >= 1.0:
                self._buckets[client] = (tokens - 1.0, now_s)
                if len(self._buckets) > MAX_CLIENTS:
                    self._forget_idle(now_s)
                return 0.0
            self._buckets[client] = (tokens, now_s)
            return (1.0 - tokens) / self.rate_per_s

    def _forget_idle(self, now_s: float) -> None:
        """Drop the clients whose bucket is full again (they are as good as new)."""
        full_after_s = self.burst / self.rate_per_s
        self._buckets = {c: (t, at) for c, (t, at) in self._buckets.items()
                         if now_s - at < full_after_s}
