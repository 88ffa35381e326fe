"""Helpers shared by the link tests (pty emulators on one simulated world, raw ports)."""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterator

import serial

from mikes.geometry import Pose
from mikes.params import Config

#: the config's start place in the bundled map's north corridor, facing east along it
START = Pose.from_deg(Config().start_pose.x_mm, Config().start_pose.y_mm, 90.0)


def fast_config(**lidar: object) -> Config:
    """Defaults with a short lidar spin-up (the emulator's is set to match)."""
    c = Config()
    opts = {"spinup_s": 0.3, **lidar}
    return dataclasses.replace(c, lidar=dataclasses.replace(c.lidar, **opts))


@contextlib.contextmanager
def sim(devices: tuple[str, ...] = ("base", "lidar"), config: Config | None = None,
        pose: Pose = START, **lidar_options: object) -> Iterator:
    """A running SimSession (emulators on ptys with stable symlinks)."""
    from mikes.sim.emulators import start_sim

    config = config or fast_config()
    opts = {"spinup_s": 0.3, **lidar_options}
    session = start_sim(config, devices=devices, pose=pose, lidar_options=opts)
    try:
        yield session
    finally:
        session.close()


def wait_until(pred: Callable[[], bool], timeout_s: float, poll_s: float = 0.002) -> float | None:
    """Seconds until ``pred()`` held, or None after ``timeout_s``."""
    t0 = time.monotonic()
    while True:
        if pred():
            return time.monotonic() - t0
        if time.monotonic() - t0 > timeout_s:
            return None
        time.sleep(poll_s)


def raw_port(path: str, timeout_s: float = 0.5, dtr: bool | None = None) -> serial.Serial:
    """A plain pyserial port on ``path`` at 115200 (DTR set before opening when given)."""
    port = serial.Serial()
    port.port = path
    port.baudrate = 115200
    port.timeout = timeout_s
    if dtr is not None:
        port.dtr = dtr
    port.open()
    return port
