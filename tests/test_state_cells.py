"""The shared state's cells and the records' cheap copy-with-changes (mikes.state, records)."""

import dataclasses
import threading

import pytest

from mikes.records import BaseStatus, replaced
from mikes.state import Cell, LinkHealth


def test_replaced_copies_the_record_with_the_changes():
    raw = BaseStatus(1.5, 7, 10, 20, 0, 0, (1, 2, 3), 4, 90, (0, 0, 9), (0, 0, 0))
    out = replaced(raw, ticks_left=11, board_us=None)
    assert out == dataclasses.replace(raw, ticks_left=11, board_us=None)
    assert type(out) is BaseStatus and out is not raw
    assert raw.ticks_left == 10  # the original is untouched
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.ticks_left = 3  # still frozen


def test_replaced_refuses_a_name_that_is_not_a_field():
    with pytest.raises(TypeError):
        replaced(LinkHealth(), base_conected=True)


def test_replaced_runs_post_init_where_a_record_has_one():
    @dataclasses.dataclass(frozen=True)
    class Checked:
        n: int

        def __post_init__(self):
            if self.n < 0:
                raise ValueError("n < 0")

    assert replaced(Checked(1), n=2) == Checked(2)
    with pytest.raises(ValueError):
        replaced(Checked(1), n=-1)


def test_a_waiter_is_woken_by_every_kind_of_change():
    cell = Cell(LinkHealth())
    for change in (lambda: cell.set(LinkHealth(base_connected=True)),
                   lambda: cell.update(lidar_connected=True),
                   lambda: cell.modify(lambda v: replaced(v, base_detail="x"))):
        _, version = cell.get_versioned()
        got = []
        waiter = threading.Thread(
            target=lambda v=version, out=got: out.append(cell.wait_newer(v, 5.0)))
        waiter.start()
        while not cell._waiting:  # in wait_newer, under the lock's condition
            threading.Event().wait(0.001)
        change()
        waiter.join(5.0)
        assert not waiter.is_alive()
        assert got[0][1] == version + 1
    assert cell.get() == LinkHealth(base_connected=True, lidar_connected=True, base_detail="x")
