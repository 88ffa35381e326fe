"""What one localizer did on one bench run (shared by :mod:`.realdata` and its peers)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Trace:
    """What one localizer did on one run: per scan, in the map's frame."""

    name: str
    est: np.ndarray  # (N, 3) estimate after each scan [x_mm, y_mm, heading_rad]
    localized: np.ndarray  # (N,) bool
    updated: np.ndarray  # (N,) bool: the scan was used (not skipped)
    time_s: np.ndarray  # (N,) seconds per scan (predict + update + estimate), wall clock
    particles: np.ndarray  # (N,) particle count after the scan
    extra: dict[str, Any] = field(default_factory=dict)
    cpu_s: np.ndarray | None = None  # (N,) the same in CPU seconds (process_time)
