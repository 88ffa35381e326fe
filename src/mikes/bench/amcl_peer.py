"""nav2's AMCL core (PyPI ``amcl``: nav2_amcl's C/C++ particle filter) as the bench's peer.

An optional benchmark extra (``pip install 'mikes[bench]'``), never a runtime dependency: a
missing package is one line and exit status 2.

It gets what mikes gets: the same map (occupied = the map's wall cells, free = the corridor, the
rest unknown, at the distance field's cell), the same scans (every beam; no return = the laser's
maximum range, as ROS reports it) and the same noisy odometry, as ROS poses (metres, radians
counter-clockwise from +x); the binding's grid starts at 0, 0, so poses go in relative to the map's
lower-left corner and come out back in the map's world frame. Parameters are nav2's defaults
(``nav2_amcl`` parameter page): 500–2000 particles, α1…α5 = 0.2, ``z_hit`` 0.5, ``z_short`` 0.05,
``z_max`` 0.05, ``z_rand`` 0.5, ``sigma_hit`` 0.2 m, ``lambda_short`` 0.1, 60 beams, recovery off
(``recovery_alpha_slow = recovery_alpha_fast = 0``), and, like nav2's node, the filter is updated
only after 0.25 m or 0.2 rad of odometry (``update_min_d``/``update_min_a``); between updates the
estimate is the last one moved by the odometry since. nav2 has no "localized" flag, and this
binding has no global initialisation (nav2's ``global_localization`` service is not in it), so the
peer runs tracking starts only; the initial covariance is mikes' ``mcl.init_spread_mm`` /
``init_spread_deg``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from mikes.errors import MikesError

#: nav2_amcl defaults.
NAV2 = {
    "min_particles": 500, "max_particles": 2000, "alpha": (0.2, 0.2, 0.2, 0.2, 0.2),
    "z_hit": 0.5, "z_short": 0.05, "z_max": 0.05, "z_rand": 0.5, "sigma_hit": 0.2,
    "lambda_short": 0.1, "chi_outlier": 0.0, "max_beams": 60,
    "recovery_alpha_slow": 0.0, "recovery_alpha_fast": 0.0,
    "update_min_d": 0.25, "update_min_a": 0.2,
}


class AmclPeer:
    """nav2's AMCL on the bench's map, scans and odometry (see the module docstring)."""

    name = "amcl"

    @staticmethod
    def check_available() -> None:
        """Raise :class:`MikesError` (one line) when the ``amcl`` package is not installed."""
        try:
            import amcl  # noqa: F401
        except ImportError:
            raise MikesError("--peer amcl needs the Python package 'amcl' (nav2's AMCL core): "
                             "pip install 'mikes[bench]'") from None

    def __init__(self, bmap, max_range_m: float, init_spread_mm: float = 300.0,
                 init_spread_deg: float = 10.0) -> None:
        import amcl

        self.amcl = amcl
        self.max_range_m = float(max_range_m)
        self.init_var = ((init_spread_mm / 1000.0) ** 2, math.radians(init_spread_deg) ** 2)
        df = bmap.distance
        rows, cols = df.shape
        cell = float(df.cell_mm)
        self.corner_mm = np.array([*df.origin_mm, 0.0])  # the grid's (0, 0) in the world
        xs = df.origin_mm[0] + (np.arange(cols) + 0.5) * cell
        ys = df.origin_mm[1] + (np.arange(rows) + 0.5) * cell
        gx, gy = np.meshgrid(xs, ys)
        free = np.asarray(bmap.contains(gx.ravel(), gy.ravel()), dtype=bool).reshape(rows, cols)
        cells = np.full((rows, cols), -1, dtype=np.int64)
        cells[free] = 0
        cells[(np.asarray(df.values_mm) <= 0.0) & ~free] = 100
        self.grid_rows = cells.tolist()  # [iy][ix], row 0 at the bottom (y up)
        self.shape = (rows, cols)
        self.cell_m = cell / 1000.0

    def _filter(self):
        a = self.amcl
        grid = a.OccupancyGrid(self.shape[1], self.shape[0], self.cell_m, 0.0, 0.0)
        grid.set_from_list(self.grid_rows)
        p = NAV2
        f = a.AMCL(p["min_particles"], p["max_particles"], p["recovery_alpha_slow"],
                   p["recovery_alpha_fast"], a.MotionParameters(*p["alpha"]),
                   a.LaserParameters(p["z_hit"], p["z_short"], p["z_max"], p["z_rand"],
                                     p["sigma_hit"], p["lambda_short"], p["chi_outlier"],
                                     p["max_beams"]),
                   "differential")
        f.set_map(grid)
        f.set_laser_pose(a.Vector3D(0.0, 0.0, 0.0))
        return f

    def _ros_scan(self, scan):
        r = np.asarray(scan.ranges_mm, dtype=np.float64) / 1000.0
        ok = np.isfinite(r) & (r > 0)
        if len(scan.valid) == len(r):
            ok &= np.asarray(scan.valid, dtype=bool)
        r = np.where(ok, np.minimum(r, self.max_range_m), self.max_range_m)
        bearing = -np.radians(np.asarray(scan.angles_deg, dtype=np.float64))
        bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
        order = np.argsort(bearing)  # ROS scans run counter-clockwise
        pairs = np.column_stack([r[order], bearing[order]]).tolist()
        return self.amcl.create_laser_scan_from_list(pairs, self.max_range_m)

    def run(self, scans, ref: np.ndarray, odo: np.ndarray, start: str, seed: int):
        """One run on the bench's inputs; returns a :class:`~mikes.bench.trace.Trace`."""
        from mikes.bench.trace import Trace
        from mikes.geometry import Pose
        from mikes.odometry import OdometryDelta

        if start != "track":
            raise MikesError("--peer amcl runs tracking starts only (the amcl package has no "
                             "global initialisation); use --start track")
        a = self.amcl
        f = self._filter()
        ref = np.asarray(ref, dtype=np.float64) - self.corner_mm
        odo = np.asarray(odo, dtype=np.float64) - self.corner_mm
        x, y, th = _to_ros(ref[0])
        vxy, vth = self.init_var
        f.set_initial_pose(a.Vector3D(x, y, th), a.create_diagonal_covariance(vxy, vxy, vth))
        n = len(scans)
        est = np.zeros((n, 3))
        upd = np.zeros(n, dtype=bool)
        times = np.zeros(n)
        cpu = np.zeros(n)
        last_odo = None
        last_est = Pose(*ref[0])
        p = NAV2
        for i, scan in enumerate(scans):
            now = Pose(*odo[i])
            t0, c0 = time.perf_counter(), time.process_time()
            moved = last_odo is None or _moved(last_odo, now, p["update_min_d"],
                                               p["update_min_a"])
            if moved:
                f.update(self._ros_scan(scan), a.Vector3D(*_to_ros(odo[i])))
                m = f.get_pose_mean()
                last_est = Pose(m.x * 1000.0, m.y * 1000.0, math.pi / 2.0 - m.theta)
                last_odo = now
                upd[i] = True
                cur = last_est
            else:
                cur = OdometryDelta.between(last_odo, now).apply(last_est)
            times[i] = time.perf_counter() - t0
            cpu[i] = time.process_time() - c0
            est[i] = (cur.x_mm, cur.y_mm, math.remainder(cur.heading_rad, 2 * math.pi))
        est += self.corner_mm
        return Trace("amcl", est, np.zeros(n, dtype=bool), upd, times, np.zeros(n, np.int64),
                     extra={"has_localized_flag": False, "particle_count_known": False},
                     cpu_s=cpu)


def _to_ros(pose) -> tuple[float, float, float]:
    """``[x_mm, y_mm, heading_rad clockwise from +y]`` → ROS ``(x_m, y_m, yaw ccw from +x)``."""
    return (float(pose[0]) / 1000.0, float(pose[1]) / 1000.0,
            math.remainder(math.pi / 2.0 - float(pose[2]), 2 * math.pi))


def _moved(a, b, min_d_m: float, min_a_rad: float) -> bool:
    d = math.hypot(b.x_mm - a.x_mm, b.y_mm - a.y_mm) / 1000.0
    turn = abs(math.remainder(b.heading_rad - a.heading_rad, 2 * math.pi))
    return d >= min_d_m or turn >= min_a_rad
