"""Pseudo-terminal endpoints for the device emulators: a serial device any client can open.

A :class:`PtyEndpoint` owns one pty pair. The emulator reads host bytes from, and writes device
bytes to, the master side; clients open the slave side (``slave_path``, e.g. ``/dev/pts/5``) or a
stable symlink to it (``link_path``), exactly like a USB serial adapter.

Unplug and re-plug: :meth:`PtyEndpoint.close` closes both fds and removes the symlink, so a
client reading the slave sees the device go away (pyserial raises ``SerialException``) and
cannot reopen it; :meth:`PtyEndpoint.reopen` makes a
new pty (a new ``/dev/pts/N``) and atomically re-points ``link_path`` at it, the way udev
re-creates ``/dev/lidar`` after a re-plug. Clients must therefore open ``link_path``.

Writes are non-blocking and drop what the tty cannot take, like a UART whose reader is not
reading (the kernel buffer overflows silently); :attr:`PtyEndpoint.dropped_bytes` counts them.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import termios
import tty
from pathlib import Path


class PtyEndpoint:
    """One pseudo-terminal pair, the master side held by an emulator.

    Parameters
    ----------
    link_path:
        Optional path of a symlink kept pointing at the current slave device (created, and
        replaced atomically on :meth:`reopen`; removed on :meth:`destroy`).
    """

    def __init__(self, link_path: str | os.PathLike[str] | None = None) -> None:
        self.link_path = Path(link_path) if link_path is not None else None
        self.master_fd: int | None = None
        self.slave_fd: int | None = None
        self.slave_path: str | None = None
        self.dropped_bytes = 0
        self.reopen()

    # ----------------------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        """True while the device is "plugged in"."""
        return self.master_fd is not None

    @property
    def path(self) -> str:
        """The path clients should open: the symlink if there is one, else the slave device."""
        if self.link_path is not None:
            return str(self.link_path)
        assert self.slave_path is not None
        return self.slave_path

    def reopen(self) -> None:
        """Plug the device (back) in: a fresh pty, raw mode, the symlink re-pointed at it."""
        self.close()
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        os.set_blocking(master, False)
        self.master_fd, self.slave_fd = master, slave
        self.slave_path = os.ttyname(slave)
        if self.link_path is not None:
            tmp = self.link_path.with_name(f".{self.link_path.name}.{os.getpid()}.tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(self.slave_path, tmp)
            os.replace(tmp, self.link_path)

    def close(self) -> None:
        """Unplug: close both sides; a client on the slave sees the device disappear.

        The symlink is removed too, as udev removes ``/dev/lidar`` on an unplug: the freed
        ``/dev/pts/N`` number is soon reused by another program's pty, and a client must not
        reopen that one through a stale link.
        """
        self._unlink()
        for name in ("master_fd", "slave_fd"):
            fd = getattr(self, name)
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
                setattr(self, name, None)

    def destroy(self) -> None:
        """Close for good (the symlink is removed)."""
        self.close()

    def _unlink(self) -> None:
        """Remove the symlink if it still points at our slave device."""
        if self.link_path is not None and self.slave_path is not None:
            with contextlib.suppress(OSError):
                if os.readlink(self.link_path) == self.slave_path:
                    self.link_path.unlink()

    # ----------------------------------------------------------------------------------------
    def wait_readable(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for host bytes; False on timeout or when closed."""
        if self.master_fd is None:
            return False
        try:
            ready, _, _ = select.select([self.master_fd], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return False
        return bool(ready)

    def read(self, max_bytes: int = 4096) -> bytes:
        """Host bytes available now (b"" when none or closed)."""
        if self.master_fd is None:
            return b""
        try:
            return os.read(self.master_fd, max_bytes)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EBADF):
                return b""
            raise

    def write(self, data: bytes) -> int:
        """Write device bytes without blocking; what does not fit is dropped (and counted)."""
        if self.master_fd is None or not data:
            return 0
        view = memoryview(data)
        written = 0
        while written < len(data):
            try:
                n = os.write(self.master_fd, view[written:])
            except BlockingIOError:
                break
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EBADF):
                    break
                raise
            if n <= 0:
                break
            written += n
        self.dropped_bytes += len(data) - written
        return written

    def line_speed(self) -> int | None:
        """The termios output speed constant the client set on the line (None if unknown)."""
        if self.slave_fd is None:
            return None
        try:
            return termios.tcgetattr(self.slave_fd)[5]
        except termios.error:
            return None
