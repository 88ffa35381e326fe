"""The pictures' module thread: drawn when the page or a file reader wants them, never more
often than the data changes, and within a share of one core (pictures degrade first)."""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

from mikes.daemon.history import History
from mikes.daemon.threads import ModuleThread

if TYPE_CHECKING:
    from mikes.daemon.core import Daemon


class RenderThread(ModuleThread):
    """The live pictures, drawn only when wanted and never before everything else.

    - The map when the web page asks for it (:meth:`fresh_map`; kept in memory,
      :attr:`map_png`), all three files every ``render.period_s`` for those who read them
      (with the page's map, when it asks within FILES_EARLY_S of that);
    - never twice for the same data: a picture of data that has not changed since the last one
      is not drawn again;
    - frames are spaced so that drawing takes at most ``render.max_cpu_share`` of one core: on a
      slow or busy machine the pictures come less often, and the localizer and the control loop
      keep their time;
    - a frame gives way to the localizer (:meth:`give_way`): it starts once the newest scan's
      control step and update are done, and pauses between its steps while a newer scan waits
      for them.
    """

    #: how long a web request waits for a fresh map before it gets the previous one
    MAP_WAIT_S = 1.0
    #: the longest one pause of a frame waits for the localizer (a scan's control step and
    #: update take a few ms; the bound keeps pictures coming if the localizer lags)
    YIELD_MAX_S = 0.1
    #: a map the page asks for this long before the files are due is drawn with them: while
    #: the page is open (a map a second) the files cost no frame of their own
    FILES_EARLY_S = 1.25

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon, "render", daemon.config.render.period_s)
        self.max_share = daemon.config.render.max_cpu_share
        self._cond = threading.Condition()
        self._map_wanted = False
        self._map_key: tuple[int, ...] | None = None  # data drawn in the newest map.png
        self._all_key: tuple[int, ...] | None = None  # data drawn in the newest set of three
        self._all_t = -1e9  # when the three were last written
        self._next_ok_t = 0.0  # earliest start of the next frame (the CPU share)
        self._stopping = False
        #: (thread CPU ms, wall ms, files written) per frame (for the bench)
        self.frame_log = History(20000, 3)
        self.files_written = 0
        #: the localizer, which the pictures give way to (see :meth:`give_way`)
        self.localizer = getattr(daemon, "mcl_thread", None)
        #: pauses that waited for the localizer, and the seconds they waited (for the bench)
        self.gave_way = 0
        self.gave_way_s = 0.0

    def data_key(self) -> tuple[int, ...]:
        """Versions of everything a picture shows: equal keys, equal pictures."""
        st = self.d.state
        return tuple(cell.get_versioned()[1] for cell in (
            st.pose, st.localization, st.scan, st.plan, st.driver, st.base, st.true_pose))

    def fresh_map(self, timeout_s: float | None = None) -> None:
        """Block until ``map.png`` shows the current data, at most ``timeout_s`` (default
        MAP_WAIT_S; returns at once when the CPU share cannot allow a frame that soon)."""
        deadline = time.monotonic() + (self.MAP_WAIT_S if timeout_s is None else timeout_s)
        with self._cond:
            if self._map_key == self.data_key() or self._next_ok_t > deadline:
                return
            self._map_wanted = True
            self._cond.notify_all()
            while self._map_wanted and not self._stopping:
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._cond.wait(left)

    @property
    def map_png(self) -> bytes | None:
        """The newest map picture (PNG bytes; None before the first frame)."""
        renderer = getattr(self, "renderer", None)
        return renderer.map_png if renderer is not None else None

    def stop_waiting(self) -> None:
        """Shutdown: the thread and any web request waiting for a map return at once."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self.localizer is not None:
            self.localizer.wake_waiters()  # a frame waiting for it stops waiting

    def setup(self) -> None:
        from mikes.render.scene import SceneRenderer

        self.renderer = SceneRenderer(self.d.bmap, self.d.config)
        self.renderer.pause = self.give_way
        self.step()

    def give_way(self) -> None:
        """Wait while the localizer has a scan to finish (at most YIELD_MAX_S): a frame starts
        right after the localizer is done with the latest scan and, between its steps, lets a
        newer one go first, so that the drawing's Python work does not hold the interpreter
        lock against an update (or the control step before it)."""
        loc = self.localizer
        if (loc is None or self._stopping or self.d.stopping.is_set() or not loc.is_alive()
                or not loc.scan_pending()):
            return
        t0 = time.monotonic()
        loc.wait_idle(self.YIELD_MAX_S)
        self.gave_way += 1
        self.gave_way_s += time.monotonic() - t0

    def wait_trigger(self) -> None:
        with self._cond:
            while not self._stopping:
                now = time.monotonic()
                due = self._next_ok_t if self._map_wanted else max(
                    self._next_ok_t, self._all_t + self.period_s)
                if now >= due:
                    return
                self._cond.wait(due - now)

    def step(self) -> None:
        now = time.monotonic()
        with self._cond:
            wanted = self._map_wanted
        key = self.data_key()  # before the snapshot: the pictures show at least this data
        every = now >= self._all_t + self.period_s - (self.FILES_EARLY_S if wanted else 0.0)
        if every:
            self._all_t = now
        draw_all = every and key != self._all_key
        draw_map = (draw_all or wanted) and key != self._map_key
        if not (draw_all or draw_map):
            with self._cond:
                self._map_wanted = False
                self._cond.notify_all()
            return
        self.give_way()  # (before the snapshot: the frame shows the localizer's newest)
        cpu0, wall0 = time.thread_time(), time.perf_counter()
        snap = self.d.backend.snapshot_for_render()
        if draw_all:
            written = len(self.renderer.render(snap))
            self._all_key = key
        else:
            # for the page alone: kept in memory (map_png), the file waits for its period
            self.renderer.draw_map_png(snap)
            written = 0
        cpu_s = time.thread_time() - cpu0
        wall_ms = (time.perf_counter() - wall0) * 1000.0
        self.files_written += written
        self.frame_log.append((cpu_s * 1000.0, wall_ms, written))
        with self._cond:
            self._map_key = key
            self._map_wanted = False
            self._next_ok_t = now + cpu_s / self.max_share
            self._cond.notify_all()
