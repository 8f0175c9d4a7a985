"""Battery records at the ground station: BATTERY_STATUS and SYS_STATUS decoded from real frames."""

from __future__ import annotations

import math

import pytest

from ecfleet.fleet.gcs.battery import BatteryBook, from_battery_status, from_sys_status
from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.sim.battery import BatteryModel, SimBattery

UNUSED = 65535


def _wire(msg: Message) -> Message:
    """``msg`` encoded by a vehicle's codec and decoded by a ground station's."""
    (decoded,) = MavlinkCodec(255, 190).feed(MavlinkCodec(2, 1).encode(msg))
    return decoded


def _drained(model: BatteryModel) -> SimBattery:
    pack = SimBattery(model, 0.8)
    params = {"BAT_LOW_THR": 0.15, "BAT_CRIT_THR": 0.07, "BAT_EMERGEN_THR": 0.05}
    params["COM_LOW_BAT_ACT"] = 3
    for _ in range(100):
        pack.step(400.0, 1.0, params, armed=True, flying=True)
    return pack


def test_battery_status_round_trip_matches_the_pack() -> None:
    model = BatteryModel(cells=6)
    pack = _drained(model)
    b = from_battery_status(2, _wire(pack.status_message()), 12.5)
    s = pack.state
    assert (b.vehicle, b.time, b.source) == (2, 12.5, "BATTERY_STATUS")
    assert b.voltage == pytest.approx(s.voltage, abs=0.01 * model.cells)  # mV per cell
    assert b.current == pytest.approx(s.current, abs=0.01)
    assert b.remaining == pytest.approx(s.remaining, abs=0.005)
    assert b.consumed_mah == pytest.approx(s.consumed_mah, abs=0.5)
    assert b.energy_j == pytest.approx(s.consumed_j, abs=50.0)
    assert b.charge_state == "OK"


def test_unknown_fields_are_nan_and_cell_one_may_hold_the_total() -> None:
    msg = mavlink.MAVLink_battery_status_message(
        0, 0, 0, 32767, [16200] + [UNUSED] * 9, -1, -1, -1, -1, 0, 0
    )
    b = from_battery_status(1, _wire(msg), 0.0)
    assert b.voltage == pytest.approx(16.2)
    assert all(math.isnan(x) for x in (b.current, b.remaining, b.consumed_mah, b.energy_j))
    assert b.charge_state == "UNDEFINED"
    s = from_sys_status(
        1, _wire(mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0)), 0
    )
    assert all(math.isnan(x) for x in (s.voltage, s.current, s.remaining))


def test_sys_status_stands_in_only_until_battery_status_arrives() -> None:
    book = BatteryBook()
    sys_status = _wire(
        mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 15000, 1200, 64, 0, 0, 0, 0, 0, 0)
    )
    first = book.feed(1, sys_status, 1.0)
    assert first is not None and first.source == "SYS_STATUS" and first.remaining == 0.64
    assert first.voltage == 15.0 and first.current == 12.0
    pack = _drained(BatteryModel())
    assert book.feed(1, _wire(pack.status_message()), 2.0) is not None
    assert book.feed(1, sys_status, 3.0) is None  # BATTERY_STATUS is the source from now on
    assert book.latest[1].source == "BATTERY_STATUS" and book.latest[1].time == 2.0
    other = mavlink.MAVLink_battery_status_message(1, 0, 0, 0, [UNUSED] * 10, -1, -1, -1, 5)
    assert book.feed(1, _wire(other), 4.0) is None  # a second battery: not the failsafe's
    assert book.remaining(1) == pytest.approx(pack.state.remaining, abs=0.005)
    assert math.isnan(book.remaining(7))
