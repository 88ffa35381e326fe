"""nav2's AMCL core (PyPI ``amcl``) as the peer of ``mikes bench realdata``.

An optional benchmark extra (``pip install 'mikes[bench]'``), never a runtime dependency: a
missing package is one line and exit status 2.
"""

from __future__ import annotations

from mikes.errors import MikesError


class AmclPeer:
    """nav2's AMCL on the bench's map, scans and odometry."""

    @staticmethod
    def check_available() -> None:
        """Raise :class:`MikesError` (one line) when the ``amcl`` package is not installed."""
        try:
            import amcl  # noqa: F401
        except ImportError:
            raise MikesError("--peer amcl needs the Python package 'amcl' (nav2's AMCL core): "
                             "pip install 'mikes[bench]'") from None
