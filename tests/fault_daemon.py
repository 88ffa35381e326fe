"""The real daemon (``mikes …``) with deterministic faults injected, for the stop-path tests.

``python tests/fault_daemon.py DIR -- ARGS…`` runs ``mikes ARGS…`` after wrapping a few calls;
each fault is switched by a file in ``DIR`` (the test creates it when the fault should begin):

- every write to the base port is logged to ``DIR/base-writes.log`` (``start end ok bytes``,
  ``time.monotonic()`` seconds, comparable across processes);
- the moment the main thread takes a stop signal from its wakeup pipe goes to
  ``DIR/signal-taken`` (the kernel may run the process's handler late on a loaded machine:
  the signal counts from then);
- ``block-base``: the next base write blocks (``base-blocked`` appears) until ``release-base``
  exists, then goes out; the port's own write timeout does not apply to it;
- ``block-plan``: the next plan (``Navigator.set_goals``, called under the navigator's lock)
  blocks (``plan-blocked`` appears) until ``release-plan`` exists;
- ``block-lidar``: a lidar write blocks (``lidar-blocked`` appears) forever;
- ``hang-lidar-flush``: the lidar port's ``flush()`` never returns.

Nothing else changes: the links, threads, signals and shutdown are the daemon's own.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path


def _wait_for(path: Path) -> None:
    while not path.exists():
        time.sleep(0.002)


def install(control: Path) -> None:
    import mikes.io.base_link as base_link
    import mikes.io.lidar_link as lidar_link
    from mikes.daemon.lifecycle import SignalPipe
    from mikes.navigation.navigator import Navigator

    original_wait = SignalPipe.wait

    def wait(self, timeout_s: float):
        signum = original_wait(self, timeout_s)
        taken = control / "signal-taken"
        if signum is not None and not taken.exists():
            taken.write_text(f"{time.monotonic():.6f}\n")
        return signum

    SignalPipe.wait = wait

    log_lock = threading.Lock()
    writes = control / "base-writes.log"

    def base_open(*args, **kwargs):
        port = original_base_open(*args, **kwargs)
        real_write = port.write

        def write(data: bytes) -> int | None:
            t0 = time.monotonic()
            if (control / "block-base").exists() and not (control / "base-blocked").exists():
                (control / "base-blocked").touch()
                _wait_for(control / "release-base")
            ok = "ok"
            try:
                return real_write(data)
            except Exception as exc:
                ok = type(exc).__name__
                raise
            finally:
                with log_lock, writes.open("a") as f:
                    f.write(f"{t0:.6f} {time.monotonic():.6f} {ok} {data.hex()}\n")

        port.write = write
        return port

    original_base_open = base_link.open_port
    base_link.open_port = base_open

    def lidar_open(*args, **kwargs):
        port = original_lidar_open(*args, **kwargs)
        real_write = port.write

        def write(data: bytes) -> int | None:
            if (control / "block-lidar").exists():
                (control / "lidar-blocked").touch()
                threading.Event().wait()  # forever
            return real_write(data)

        def flush() -> None:
            if (control / "hang-lidar-flush").exists():
                threading.Event().wait()

        port.write = write
        port.flush = flush
        return port

    original_lidar_open = lidar_link.open_port
    lidar_link.open_port = lidar_open

    original_set_goals = Navigator.set_goals

    def set_goals(self, *args, **kwargs):
        if (control / "block-plan").exists() and not (control / "plan-blocked").exists():
            (control / "plan-blocked").touch()
            _wait_for(control / "release-plan")
        return original_set_goals(self, *args, **kwargs)

    Navigator.set_goals = set_goals


def signal_taken(control: Path) -> float | None:
    """When the daemon's main thread took the first stop signal (``time.monotonic()``)."""
    path = control / "signal-taken"
    return float(path.read_text()) if path.exists() else None


def read_base_writes(control: Path) -> list[tuple[float, float, str, bytes]]:
    """The base writes logged so far: (start, end, outcome, bytes)."""
    path = control / "base-writes.log"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 4:
            out.append((float(parts[0]), float(parts[1]), parts[2], bytes.fromhex(parts[3])))
    return out


if __name__ == "__main__":
    control_dir = Path(sys.argv[1])
    rest = sys.argv[2:]
    if rest[:1] == ["--"]:
        rest = rest[1:]
    install(control_dir)
    from mikes.cli import main

    raise SystemExit(main(rest))
