"""Where mikes finds its own files and puts its outputs.

- The bundled files (the pavilion map, the default config) are package data in ``mikes/data``,
  so a wheel installed anywhere finds them (:func:`bundled`).
- Logs and pictures go to a per-user state folder unless the config names a directory
  (:func:`state_dir`): ``$STATE_DIRECTORY`` when systemd sets it (``StateDirectory=mikes`` →
  ``/var/lib/mikes``), else ``$XDG_STATE_HOME/mikes``, else ``~/.local/state/mikes``.
- Output paths are checked before the work that fills them (:func:`output_file`,
  :func:`output_dir`): a folder where a file is wanted, a path under a file or a place that
  cannot be written is one line naming it (MikesError), not a traceback after the work.
"""

from __future__ import annotations

import os
from pathlib import Path

from mikes.errors import MikesError

#: The package's data folder (maps/pavilion_i.svg, mikes.yaml).
DATA_DIR = Path(__file__).resolve().parent / "data"


def bundled(relative: str | os.PathLike[str]) -> Path:
    """The bundled file ``relative`` (e.g. ``maps/pavilion_i.svg``) inside the package."""
    return DATA_DIR / relative


def state_dir() -> Path:
    """The folder of this user's logs and pictures (not created here)."""
    systemd = os.environ.get("STATE_DIRECTORY")
    if systemd:
        return Path(systemd.split(":")[0])
    xdg = os.environ.get("XDG_STATE_HOME")
    if xdg and Path(xdg).is_absolute():
        return Path(xdg) / "mikes"
    return Path.home() / ".local" / "state" / "mikes"


def log_dir(configured: str | None) -> Path:
    """``log_dir`` of the config, or ``<state>/logs``."""
    return Path(configured).expanduser() if configured else state_dir() / "logs"


def pictures_dir(configured: str | None) -> Path:
    """``render.output_dir`` of the config, or ``<state>/out``."""
    return Path(configured).expanduser() if configured else state_dir() / "out"


def _first_existing(path: Path) -> Path:
    """The nearest existing ancestor of ``path`` (``path`` itself when it exists)."""
    probe = path.absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe


def output_dir(path: str | os.PathLike[str], what: str, shown: str | None = None) -> Path:
    """Create the directory ``path`` (and its parents) or raise one line naming ``what`` and
    ``shown`` (default: the path)."""
    p = Path(path).expanduser()
    shown = shown or os.fspath(path)
    existing = _first_existing(p)
    if existing.exists() and not existing.is_dir():
        raise MikesError(f"{what} {shown}: {existing} is a file, not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MikesError(f"{what} {shown}: cannot create {p}: {exc.strerror or exc}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise MikesError(f"{what} {shown}: {p} is not writable")
    return p


def check_output_dir(path: str | os.PathLike[str], what: str) -> Path:
    """Check, without creating anything, that the directory ``path`` could be made and written:
    its nearest existing ancestor is a writable directory. One line naming ``what`` otherwise.
    For commands that must leave nothing behind when they fail on their input."""
    p = Path(path).expanduser()
    shown = os.fspath(path)
    existing = _first_existing(p)
    if not existing.is_dir():
        raise MikesError(f"{what} {shown}: {existing} is a file, not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise MikesError(f"{what} {shown}: {existing} is not writable")
    return p


def output_file(path: str | os.PathLike[str], what: str) -> Path:
    """Check that the file ``path`` can be written (its folder is made); one line otherwise.

    A path ending in ``/`` or naming an existing directory is refused: the file name is
    missing.
    """
    text = os.fspath(path)
    p = Path(text).expanduser()
    if text.endswith(os.sep) or p.is_dir():
        raise MikesError(f"{what} {text}: is a directory; give a file name "
                         f"(e.g. {Path(text) / 'out.png'})")
    output_dir(p.parent, what, text)
    if p.exists() and not os.access(p, os.W_OK):
        raise MikesError(f"{what} {text}: file is not writable")
    return p
