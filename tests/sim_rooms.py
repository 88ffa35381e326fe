"""Hand-made worlds for the simulator tests (no tests here): rooms of wall segments."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from mikes.geometry import Pose
from mikes.params import RobotParams, SimParams
from mikes.sim.scenario import Scenario
from mikes.sim.world import World


class Room:
    """A stand-in for BuildingMap: walls, optional doors (one wall row each)."""

    def __init__(self, walls: list[list[float]], doors: dict[str, int] | None = None) -> None:
        self.walls_mm = np.asarray(walls, dtype=np.float64)
        self.glass_door_mask = np.zeros(len(self.walls_mm), dtype=bool)
        self.doors = [
            SimpleNamespace(name=n, segment_mm=self.walls_mm[i], wall_index=i,
                            goal_mm=0.5 * (self.walls_mm[i, :2] + self.walls_mm[i, 2:]))
            for n, i in (doors or {}).items()
        ]
        xs, ys = self.walls_mm[:, [0, 2]], self.walls_mm[:, [1, 3]]
        self.width_mm, self.height_mm = float(xs.max()), float(ys.max())

    def door(self, name: str):
        return next(d for d in self.doors if d.name == name)


def box_room(w: float = 4000.0, h: float = 4000.0) -> Room:
    """A closed rectangular room, corners (0, 0) and (w, h)."""
    return Room([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]])


QUIET = dict(
    wheel_scale_error_frac=0.0, wheel_mismatch_frac=0.0, wheel_travel_noise_frac=0.0,
    heading_noise_deg=0.0, turn_slip_bias_frac=0.0, turn_slip_noise_frac=0.0,
    compass_noise_deg=0.0, lidar_angle_jitter_deg=0.0, lidar_range_noise_frac=0.0,
    lidar_range_noise_far_frac=0.0, lidar_dropout_frac=0.0,
)


def sim_params(quiet: bool = False, **changes) -> SimParams:
    """Default simulator params, optionally without any noise, with changes."""
    base = dict(QUIET) if quiet else {}
    base.update(changes)
    return dataclasses.replace(SimParams(), **base)


def make_world(room: Room | None = None, pose: Pose | None = None, seed: int = 1,
               quiet: bool = False, scenario: Scenario | None = None, **changes) -> World:
    """A world in ``room`` (default a 4 m box) with no random magnetic disturbances."""
    room = room if room is not None else box_room()
    pose = pose if pose is not None else Pose(2000.0, 2000.0, 0.0)
    if scenario is None:
        scenario = Scenario(compass_disturbances=[])
    return World(room, sim_params(quiet, **changes), RobotParams(), np.random.default_rng(seed),
                 pose, scenario)
