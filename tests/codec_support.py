"""Helpers shared by the codec tests (test_protocol_*.py)."""

from __future__ import annotations

import numpy as np

from mikes.records import BaseStatus


def random_status(
    rng: np.random.Generator, firmware: str, t_s: float = 0.0, debug_max: int = 256
) -> BaseStatus:
    """A status with every field drawn uniformly over its range (``debug`` below ``debug_max``)
    and only the fields ``firmware`` sends."""
    i16 = [int(v) for v in rng.integers(-(2**15), 2**15, 11)]
    return BaseStatus(
        t_s=t_s,
        board_us=int(rng.integers(0, 2**32)) if firmware == "current" else None,
        ticks_left=int(rng.integers(-(2**31), 2**31)),
        ticks_right=int(rng.integers(-(2**31), 2**31)),
        speed_left_dps=i16[0],
        speed_right_dps=i16[1],
        ir_raw=(i16[2], i16[3], i16[4]),
        cube_raw=i16[5],
        compass_deg=int(rng.integers(0, 360)),
        accel=(i16[6], i16[7], i16[8]),
        gyro=(i16[9], i16[10], 0),
        debug=int(rng.integers(0, debug_max)) if firmware == "2016" else None,
    )
