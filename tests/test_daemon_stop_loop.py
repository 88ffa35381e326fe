"""The real daemon on the emulators, started and stopped (SIGTERM) over and over: every run
exits 0 within 2 s with ``@S`` the first command after the signal. Prints the exit times.

``MIKES_STOP_LOOP_RUNS`` sets the number of runs (default 50)."""

from __future__ import annotations

import os
import random
import time

import pytest
from daemon_harness import SLACK, SimDaemon

from mikes.records import Stop, Velocity

pytestmark = pytest.mark.realtime

RUNS = int(os.environ.get("MIKES_STOP_LOOP_RUNS", "50"))


@pytest.mark.timeout(60 + 15 * RUNS)
def test_start_stop_loop(tmp_path, capsys):
    rng = random.Random(10)
    times, moved = [], 0
    for i in range(RUNS):
        run_dir = tmp_path / f"run{i}"
        run_dir.mkdir()
        d = SimDaemon(run_dir, args=("--goal", "I3"))
        try:
            d.wait_ready()
            time.sleep(rng.uniform(0.0, 1.5))  # standing, planning, localizing or driving
            d.wait_next_command(0.5)
            t_signal = time.monotonic()
            rc, elapsed = d.terminate()
            after = d.wait_received_after(t_signal, settle_s=0.1)
            before = [c for t, c in list(d.received) if t < t_signal]
            if any(isinstance(c, Velocity) for c in before):
                moved += 1
                assert after and isinstance(after[0], Stop), (i, after[:3])
            assert not any(isinstance(c, Velocity) and (c.left_dps or c.right_dps)
                           for c in after), (i, after)
            assert rc == 0, (i, d.output())
            times.append(elapsed)
        finally:
            d.close()
    with capsys.disabled():
        print(f"\nstop loop: {RUNS} runs ({moved} while driving), exit after SIGTERM: "
              f"median {sorted(times)[len(times) // 2]:.3f} s, max {max(times):.3f} s; all "
              f"(s): {' '.join(f'{t:.2f}' for t in times)}")
    assert max(times) < 2.0 * SLACK
