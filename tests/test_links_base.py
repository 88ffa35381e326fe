"""The base board's link: counter continuity (pure), and the real link over a pty emulator."""

from __future__ import annotations

import dataclasses
import time

import pytest
from links_support import fast_config, sim, wait_until

from mikes.io.base_link import BaseLink, CounterTracker
from mikes.records import BaseStatus, MotorPower, PauseStatus, ResumeStatus, Stop, Velocity

# --------------------------------------------------------------------------------------------
# CounterTracker (pure)


def st(t_s: float, left: int, right: int, board_us: int | None = None) -> BaseStatus:
    return BaseStatus(t_s, board_us, left, right, 0, 0, (0, 0, 0), 0, 0, (0, 0, 0), (0, 0, 0))


def test_continuous_counters_pass_unchanged():
    tr = CounterTracker(600.0)
    for i in range(50):
        out, ev = tr.update(st(i * 0.02, 5 * i, 4 * i, 20_000 * i))
        assert ev is None
        assert (out.ticks_left, out.ticks_right, out.board_us) == (5 * i, 4 * i, 20_000 * i)


def test_board_clock_wrap_is_removed():
    tr = CounterTracker(600.0)
    start = 2**32 - 50_000
    board = [(start + 20_000 * i) % 2**32 for i in range(6)]
    outs = [tr.update(st(i * 0.02, i, i, b))[0].board_us for i, b in enumerate(board)]
    assert outs == [start + 20_000 * i for i in range(6)]
    assert all(b > a for a, b in zip(outs, outs[1:], strict=False))


def test_board_reset_is_an_event_and_the_counters_stay_continuous():
    tr = CounterTracker(600.0)
    for i in range(10):
        tr.update(st(i * 0.02, 1000 + 5 * i, 2000 + 5 * i, 500_000_000 + 20_000 * i))
    # the board rebooted: micros() restarts near 1.3 s, counters restart at 0 (+3 since then)
    out, ev = tr.update(st(0.30, 3, 3, 1_300_000))
    assert ev is not None and ev.kind == "reset" and ev.board_reset
    assert ev.raw_before == (1045, 2045) and ev.raw_after == (3, 3)
    assert (out.ticks_left, out.ticks_right) == (1048, 2048)
    assert out.board_us > 500_000_000 + 20_000 * 9
    out2, ev2 = tr.update(st(0.32, 8, 8, 1_320_000))
    assert ev2 is None
    assert (out2.ticks_left, out2.ticks_right) == (1053, 2053)
    assert out2.board_us - out.board_us == 20_000


def test_reset_counters_sent_by_the_host_is_absorbed():
    tr = CounterTracker(600.0)
    tr.update(st(0.0, 300, 310, 0))
    tr.update(st(0.02, 302, 312, 20_000))
    tr.note_reset_sent(0.03)
    out, ev = tr.update(st(0.04, 1, 1, 40_000))
    assert ev is not None and ev.kind == "reset" and not ev.board_reset
    assert (out.ticks_left, out.ticks_right) == (303, 313)


def test_impossible_jump_is_an_event_with_no_motion():
    tr = CounterTracker(600.0)
    tr.update(st(0.0, 100, 100, 0))
    out, ev = tr.update(st(0.02, 90_000, 100, 20_000))
    assert ev is not None and ev.kind == "jump"
    assert (out.ticks_left, out.ticks_right) == (100, 100)
    out, _ = tr.update(st(0.04, 90_004, 104, 40_000))
    assert (out.ticks_left, out.ticks_right) == (104, 104)


def test_old_firmware_without_timestamps():
    tr = CounterTracker(600.0)
    tr.update(st(0.0, 5000, 5000))
    out, ev = tr.update(st(0.02, 0, 0))
    assert ev is not None and ev.kind == "reset"
    assert out.board_us is None and out.ticks_left == 5000


# --------------------------------------------------------------------------------------------
# The real link against the emulator


def base_params(session, **kw):
    base, _ = session.link_params(fast_config())
    return dataclasses.replace(base, **kw)


def test_status_lines_arrive_with_host_timestamps():
    with sim(("base",)) as s, BaseLink(base_params(s)) as link:
        before = time.monotonic()
        status = link.wait_status(3.0, after_t_s=0.0)
        assert status is not None
        assert status.t_s >= before - 0.1
        assert status.board_us is not None
        assert wait_until(lambda: link.counters["statuses"] >= 20, 3.0) is not None
        assert link.counters["malformed"] == 0
        assert not link.stale and link.connected


def test_velocity_forward_turns_both_counters_at_the_commanded_rate():
    speed = 150  # deg/s of wheel rotation → 60 ticks/s
    with sim(("base",)) as s, BaseLink(base_params(s)) as link:
        assert link.wait_status(3.0, after_t_s=0.0) is not None
        assert link.send(Velocity(speed, speed))
        time.sleep(1.5)  # the regulator's ramp (laziness 7)
        a = link.last_status
        time.sleep(1.0)
        b = link.last_status
        link.send(Stop())
    dt = (b.board_us - a.board_us) / 1e6
    expected = speed * dt / 360.0 * 144
    for d in (b.ticks_left - a.ticks_left, b.ticks_right - a.ticks_right):
        assert d == pytest.approx(expected, rel=0.15)
    assert s.base.commands[0][1] == Velocity(speed, speed)


def test_motor_power_moves_the_simulated_robot():
    with sim(("base",)) as s, BaseLink(base_params(s)) as link:
        assert link.wait_status(3.0, after_t_s=0.0) is not None
        start = s.robot.true_pose
        link.send(MotorPower(30, 30))
        assert wait_until(lambda: link.last_status.ticks_left > 20, 5.0) is not None
        link.send(Stop())
        assert s.robot.true_pose.x_mm > start.x_mm + 20  # heading 90°: forward is +x


def test_pause_and_resume_status_lines():
    with sim(("base",)) as s, BaseLink(base_params(s)) as link:
        assert link.wait_status(3.0, after_t_s=0.0) is not None
        link.send(PauseStatus())
        assert wait_until(lambda: link.stale, 2.0) is not None
        n = link.counters["statuses"]
        time.sleep(0.1)
        assert link.counters["statuses"] <= n + 1
        link.send(ResumeStatus())
        assert wait_until(lambda: not link.stale, 2.0) is not None
        assert link.connected
        assert not s.base.plugged or s.base.parser.malformed == 0


def test_out_of_range_command_raises_before_sending():
    with sim(("base",)) as s, BaseLink(base_params(s)) as link:
        assert link.wait_status(3.0, after_t_s=0.0) is not None
        with pytest.raises(ValueError):
            link.send(Velocity(1000, 0))
        time.sleep(0.05)
        assert link.counters["commands_sent"] == 0
        assert len(s.base.commands) == 0


def test_unplug_marks_stale_within_200_ms_and_replug_reconnects_within_2_s():
    with sim(("base",)) as s, BaseLink(base_params(s)) as link:
        assert link.wait_status(3.0, after_t_s=0.0) is not None
        for _ in range(2):
            s.base.unplug()
            stale_after = wait_until(lambda: link.stale, 1.0)
            assert stale_after is not None and stale_after <= 0.2
            assert wait_until(lambda: not link.connected, 1.0) is not None
            assert not link.send(Stop())  # dropped while unplugged, and said so
            time.sleep(0.7)  # the link backs off meanwhile
            s.base.replug()
            back_after = wait_until(lambda: not link.stale, 3.0)
            assert back_after is not None and back_after <= 2.0
        assert link.counters["connects"] == 3


def test_board_reboot_on_replug_keeps_the_published_counters_continuous():
    seen = []
    with sim(("base",)) as s, BaseLink(base_params(s), on_status=seen.append) as link:
        assert link.wait_status(3.0, after_t_s=0.0) is not None
        link.send(Velocity(200, 200))
        assert wait_until(lambda: link.last_status.ticks_left > 60, 5.0) is not None
        s.base.unplug()
        time.sleep(0.3)
        s.base.replug(reset=True)  # the board rebooted: micros() and the counters restart
        assert wait_until(lambda: link.discontinuities, 3.0) is not None
        time.sleep(0.2)
        event = link.discontinuities[0]
        assert event.board_reset and event.kind == "reset"
        assert link.last_raw_status.ticks_left < event.offset_left
    lefts = [x.ticks_left for x in seen]
    boards = [x.board_us for x in seen]
    assert all(b >= a for a, b in zip(lefts, lefts[1:], strict=False))
    assert all(b > a for a, b in zip(boards, boards[1:], strict=False))


def test_missing_device_is_retried_with_backoff_until_it_appears(tmp_path):
    from mikes.params import BaseLinkParams
    from mikes.sim.emulators import start_sim

    path = tmp_path / "base"
    with BaseLink(BaseLinkParams(device=str(path), reconnect_max_s=0.5)) as link:
        time.sleep(0.3)
        assert link.stale and not link.connected
        assert "No such file" in (link.last_error or "") or link.last_error
        session = start_sim(fast_config(), devices=("base",), base_link=path)
        try:
            assert wait_until(lambda: not link.stale, 2.0) is not None
        finally:
            session.close()


def test_counters_restarted_after_a_reconnect_are_a_reset_even_if_the_clock_cannot_tell():
    tr = CounterTracker(600.0)
    tr.update(st(0.0, 400, 380, 1_000_000))
    tr.update(st(0.02, 402, 382, 1_020_000))
    # reconnected 0.4 s later; the rebooted board's clock happens to read a plausible value
    out, ev = tr.update(st(0.42, 2, 1, 1_300_000), new_connection=True)
    assert ev is not None and ev.kind == "reset" and ev.board_reset
    assert (out.ticks_left, out.ticks_right) == (404, 383)
    assert out.board_us > 1_020_000
    # a reconnect to a board that kept running (counters where they were) is no event
    out, ev = tr.update(st(1.0, 10, 9, 1_880_000), new_connection=True)
    assert ev is None


@pytest.mark.parametrize("firmware", ["2017", "2016"])
def test_old_firmware_variants_end_to_end(firmware):
    config = fast_config()
    config = dataclasses.replace(config, base=dataclasses.replace(config.base,
                                                                  firmware=firmware))
    with sim(("base",), config=config) as s:
        base, _ = s.link_params(config)
        with BaseLink(base) as link:
            status = link.wait_status(3.0, after_t_s=0.0)
            assert status is not None and status.board_us is None
            assert (status.debug is not None) == (firmware == "2016")
            assert link.counters["malformed"] == 0


def test_a_board_gone_silent_is_reopened():
    with sim(("base",)) as s, BaseLink(base_params(s, reopen_after_silence_s=0.4)) as link:
        assert link.wait_status(3.0, after_t_s=0.0) is not None
        with s.robot.lock:
            s.robot.world.status_enabled = False  # the board hangs, the port stays open
        assert wait_until(lambda: link.counters["disconnects"] >= 1, 3.0) is not None
        assert "no byte for 0.4 s" in (link.last_error or "")
        with s.robot.lock:
            s.robot.world.status_enabled = True
        assert wait_until(lambda: not link.stale, 3.0) is not None
        assert link.counters["connects"] >= 2
