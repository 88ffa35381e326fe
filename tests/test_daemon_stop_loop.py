"""The real daemon on the emulators, started and stopped (SIGTERM) over and over: every run
exits 0 within 2 s with ``@S`` the first command the daemon writes after it took the signal (its
own write log, tests/fault_daemon.py with no fault on; the kernel may run a loaded process's
signal handler late, so the loop prints that delay too) and the last one the board reads.
Prints the exit times.

``MIKES_STOP_LOOP_RUNS`` sets the number of runs (default 50)."""

from __future__ import annotations

import os
import random
import time

import pytest
from daemon_harness import SLACK, SimDaemon
from fault_daemon import read_base_writes, signal_taken

from mikes.protocol.base import encode_command
from mikes.records import Stop

pytestmark = pytest.mark.realtime

RUNS = int(os.environ.get("MIKES_STOP_LOOP_RUNS", "50"))
STOP = encode_command(Stop())


@pytest.mark.timeout(60 + 15 * RUNS)
def test_start_stop_loop(tmp_path, capsys):
    rng = random.Random(10)
    times, taken_ms, moved = [], [], 0
    for i in range(RUNS):
        run_dir = tmp_path / f"run{i}"
        (run_dir / "faults").mkdir(parents=True)  # no fault switched on: the write log only
        d = SimDaemon(run_dir, args=("--goal", "I3"), faults=run_dir / "faults")
        try:
            d.wait_ready()
            time.sleep(rng.uniform(0.0, 1.5))  # standing, planning, localizing or driving
            d.wait_next_command(0.5)
            t_signal = time.monotonic()
            rc, elapsed = d.terminate()
            writes = read_base_writes(run_dir / "faults")
            t_taken = signal_taken(run_dir / "faults")
            assert t_taken is not None, (i, d.output())
            taken_ms.append((t_taken - t_signal) * 1000.0)
            begun_after = [w[3] for w in writes if w[0] >= t_taken]  # what the daemon wrote
            if any(w[3] != STOP for w in writes if w[0] < t_taken):
                moved += 1
                assert begun_after[:1] == [STOP], (i, begun_after[:3])
            assert all(b == STOP for b in begun_after), (i, begun_after)
            assert d.wait_received_after(t_signal, settle_s=0.1)[-1:] == [Stop()], i
            assert rc == 0, (i, d.output())
            times.append(elapsed)
        finally:
            d.close()
    with capsys.disabled():
        print(f"\nstop loop: {RUNS} runs ({moved} while driving), exit after SIGTERM: "
              f"median {sorted(times)[len(times) // 2]:.3f} s, max {max(times):.3f} s; signal "
              f"taken by the main thread after: median {sorted(taken_ms)[len(taken_ms) // 2]:.1f}"
              f" ms, max {max(taken_ms):.1f} ms; exit times (s): "
              f"{' '.join(f'{t:.2f}' for t in times)}")
    assert max(times) < 2.0 * SLACK
