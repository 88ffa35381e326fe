"""The simulator: a world model (physics, sensors, lidar, scenario) and a lockstep runner.

``World`` (world.py) obeys the base board's commands and produces its status lines and the
lidar's samples; ``LockstepSim`` (lockstep.py) runs it headless, faster than real time, through
the real codecs; the pty emulators (emulators.py) serve it on pseudo-terminals.
"""

from mikes.sim.scenario import Scenario, load_scenario, random_obstacles
from mikes.sim.world import World

__all__ = ["LockstepSim", "Scenario", "World", "load_scenario", "random_obstacles"]


def __getattr__(name: str):
    """``mikes.sim.LockstepSim`` without importing the codecs for users of World alone."""
    if name == "LockstepSim":
        from mikes.sim.lockstep import LockstepSim

        return LockstepSim
    raise AttributeError(name)
