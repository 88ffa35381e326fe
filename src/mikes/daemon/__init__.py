"""The robot daemon (``mikes``), like the old ``mikes.c``: links, module threads, views.

One concern per module: :mod:`~mikes.daemon.core` (wiring, start, stop),
:mod:`~mikes.daemon.lifecycle` (signals, the exit status), :mod:`~mikes.daemon.motors` (the
motor gate), :mod:`~mikes.daemon.threads` and :mod:`~mikes.daemon.control` (the module
threads), :mod:`~mikes.daemon.pose` (pose fusion), :mod:`~mikes.daemon.backend` (the web
backend, the keyboard, the pictures' snapshot).

Threads, and what each owns:

- ``base-link`` / ``base-writer`` / ``lidar-link`` (:mod:`mikes.io`): the serial ports. Their
  callbacks publish into :class:`~mikes.state.SharedState` (newest status, newest scan); the
  base link's also runs the odometry module, ``odometry``
  (:class:`~mikes.daemon.threads.OdometryModule`), which integrates every status line as it
  is read (:class:`~mikes.odometry.Odometry`) and keeps the robot's map pose moving between
  localizer fixes — in that thread, so a status line costs one wake-up, not two.
- ``link-health``: keeps the links' connected flags current (and the simulator's true pose).
- ``mcl``: on every new scan, feeds the odometry increment up to the scan's own time stamp
  (``Odometry.pose_at(scan.t_s)``) and the scan (with the compass) to :class:`~mikes.mcl.Mcl`,
  whose estimate is jump-gated (:mod:`mikes.mcl.gate`); the robot's pose is set from the
  estimate only when it is ``localized``. With ``daemon.localize_from: start_pose`` the robot
  may drive by odometry from the configured start pose until the first fix; with ``global`` it
  turns in place until the first fix.
- ``planner``: plans the current leg of the goal queue when it changes, when the follower asks,
  or when a temporary obstacle blocks the path.
- ``control`` (follower + driver + safety): on every new scan, and every
  ``safety.check_period_ms`` without one, decides the one motor command. It acts only on fresh
  data: a scan older than ``safety.scan_max_age_ms``, a base status older than
  ``safety.base_max_age_ms``, a link down, or localization lost for ``safety.lost_max_s`` while
  driving → ``@S`` and the state says why (:func:`~mikes.daemon.decide.safety_reason`). The
  keyboard and the web's teleop go through the same gate. The decision is a pure function
  (:mod:`mikes.daemon.decide`); the thread is a thin loop around it.
- ``render``: the PNGs every ``render.period_s`` (:mod:`mikes.render.scene`) when ``show_gui``.
- ``web``: the page and JSON API (:mod:`mikes.web.server`).
- ``teleop``: the keyboard when ``teleop`` / ``--teleop`` (:mod:`mikes.teleop`).
- with ``sim`` / ``--sim``: the simulated world's device emulators on pseudo-terminals
  (:mod:`mikes.sim.emulators`), and the links pointed at them — the code under test is the code
  that runs on the robot.

Every motor command goes through :class:`~mikes.daemon.motors.Motors`, a gate that never waits
for the port: the base link's writer thread owns it and sends ``@S`` before anything queued.
From the moment SIGINT/SIGTERM arrives the main thread closes the gate, so the first command
written after it is ``@S``; then the lidar (STOP, PWM 0) and everything else stop, each step
bounded, and the process exits 0 within 2 s (a watchdog guarantees it:
:mod:`mikes.daemon.lifecycle`). A module thread that raises logs its traceback, stops the motors
and makes the daemon exit with status 1 (systemd's ``Restart=on-failure`` restarts it). Fault
injection: :mod:`mikes.daemon.threads`.
"""

from mikes.daemon.control import ControlThread
from mikes.daemon.core import Daemon
from mikes.daemon.decide import safety_reason
from mikes.daemon.lifecycle import run_daemon, with_resolved_map
from mikes.daemon.motors import Motors
from mikes.daemon.threads import MclThread

__all__ = ["ControlThread", "Daemon", "MclThread", "Motors", "run_daemon", "safety_reason",
           "with_resolved_map"]
