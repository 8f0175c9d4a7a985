"""Sans-I/O vehicle state and reading tagging, fed with MAVLink messages built here."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.fleet.gcs.readings import ReadingTagger
from ecfleet.fleet.gcs.state import PositionHistory, VehicleState
from ecfleet.fleet.mavlink import px4
from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame

ORIGIN = Geodetic(45.4064, 11.8768, 30.0)


def _msg(msg: mavlink.MAVLink_message, sysid: int = 1, compid: int = 1) -> mavlink.MAVLink_message:
    """Round-trip through the wire so source ids are set as they are on received messages."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    out = mavlink.MAVLink(None)
    return out.parse_buffer(msg.pack(mav))[0]


def heartbeat(mode: str, armed: bool, compid: int = 1) -> mavlink.MAVLink_message:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    )
    return _msg(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            base,
            px4.custom_mode_for(mode),
            4,
            3,
        ),
        compid=compid,
    )


def local_position(t_ms: int, p: np.ndarray, v: np.ndarray) -> mavlink.MAVLink_message:
    return _msg(mavlink.MAVLink_local_position_ned_message(t_ms, *map(float, p), *map(float, v)))


def origin_msg(g: Geodetic) -> mavlink.MAVLink_message:
    return _msg(
        mavlink.MAVLink_gps_global_origin_message(
            round(g.latitude * 1e7), round(g.longitude * 1e7), round(g.altitude * 1e3), 0
        )
    )


def reading(t_ms: int, value: float) -> mavlink.MAVLink_message:
    return _msg(mavlink.MAVLink_named_value_float_message(t_ms, b"FIELD", value))


def _line(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A straight constant-velocity path: start point (3,) and velocity (3,) m/s."""
    return rng.uniform(-50, 50, 3), rng.uniform(-8, 8, 3)


def test_history_interpolation_is_exact_on_a_straight_line(rng: np.random.Generator) -> None:
    p0, v = _line(rng)
    h = PositionHistory(64)
    times = np.cumsum(rng.integers(20, 50, size=40))
    for t in times:
        h.add(int(t), tuple(p0 + v * t / 1000.0), tuple(v))
    query = rng.uniform(times[0], times[-1], size=25)
    expected = p0 + np.outer(query / 1000.0, v)
    assert np.allclose(h.interpolate(query), expected, atol=1e-9)


def test_history_out_of_order_and_duplicates(rng: np.random.Generator) -> None:
    h = PositionHistory(16)
    times = rng.permutation(np.arange(0, 30) * 33)
    for t in times:
        h.add(int(t), (t * 1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    h.add(int(times[-1]), (1e9, 0.0, 0.0), (0.0, 0.0, 0.0))  # duplicate time: dropped
    s = h.samples
    assert h.n == 16
    assert np.all(np.diff(s[:, 0]) > 0)
    assert np.array_equal(s[:, 0], s[:, 1])  # every kept row is the one added for its time
    assert h.out_of_order > 0


def _flying(state: VehicleState, times: range, now: float = 0.0) -> list[str]:
    """Feed positions at ``times`` (ms) on a straight line; the kinds of the events they cause."""
    kinds = []
    for t in times:
        p = np.array([(t / 1000.0) % 100.0, 2.0, -10.0])
        at = now + (t - times.start) / 1000.0
        kinds += [e.kind for e in state.feed(local_position(t, p, np.zeros(3)), at)]
    return kinds


def test_a_reboot_is_believed_once_later_samples_confirm_it() -> None:
    state = VehicleState(1, MissionFrame(ORIGIN))
    assert _flying(state, range(100_000, 101_000, 100)) == []
    assert _flying(state, range(0, 200, 100), now=101.0) == []  # two samples: not yet believed
    assert state.boots == 0 and state.history.latest[0] == 100_900
    assert _flying(state, range(200, 300, 100), now=101.2) == ["vehicle_rebooted"]
    assert state.boots == 1 and state.history.samples[:, 0].tolist() == [0, 100, 200]
    assert state.implausible == {"position": 0, "geodetic": 0, "time": 0}


@pytest.mark.parametrize("forged_ms", [2**32 - 1, 50, 130_000])
def test_one_forged_time_never_makes_genuine_samples_look_like_a_reboot(forged_ms: int) -> None:
    state = VehicleState(1, MissionFrame(ORIGIN))
    events = _flying(state, range(100_000, 105_000, 100))
    events += _flying(state, range(forged_ms, forged_ms + 1))  # one packet off the timeline
    events += _flying(state, range(105_000, 130_000, 100))  # the genuine ones carry on
    assert events == [] and state.boots == 0
    assert state.history.latest[0] == 129_900 and state.history.n == state.history.capacity
    assert state.implausible["time"] == 1


def test_a_forged_timeline_beside_the_genuine_one_is_never_believed() -> None:
    """Bursts of consistent forged samples between genuine ones: the genuine stream never stops."""
    state = VehicleState(1, MissionFrame(ORIGIN))
    events = []
    for k in range(200):
        now = 0.1 * k
        genuine = local_position(100_000 + 100 * k, np.array([1.0, 2.0, -10.0]), np.zeros(3))
        events += state.feed(genuine, now)
        for j in range(3):  # a whole timeline's worth of confirmation, every time
            t = 10**9 + 300 * k + 100 * j
            events += state.feed(local_position(t, np.zeros(3), np.zeros(3)), now + 0.03 * j)
    assert events == [] and state.boots == 0 and state.history.latest[0] == 100_000 + 19_900
    assert state.implausible["time"] == 597  # the last burst still waits as a candidate


def test_a_pause_is_a_confirmed_forward_jump_and_clock_jump_events_are_rate_limited() -> None:
    state = VehicleState(1, MissionFrame(ORIGIN))
    kinds = _flying(state, range(0, 1000, 100))
    kinds += _flying(state, range(21_000, 22_000, 100), now=21.0)  # 20 s paused
    assert kinds == ["time_jump"] and state.history.samples[0, 0] == 21_000
    # Many reboots in a row (or a relentless forger of whole timelines): each counted, reported
    # at most every 10 s of controller time.
    kinds = []
    for k in range(20):
        start = 50_000 if k % 2 else 0
        kinds += _flying(state, range(start, start + 300, 100), now=40.0 + k * 0.5)
    assert state.boots == 10 and kinds == ["vehicle_rebooted"]
    assert _flying(state, range(0, 300, 100), now=51.0) == ["vehicle_rebooted"]


def test_an_origin_or_fix_off_the_globe_is_dropped_and_counted() -> None:
    state = VehicleState(1, MissionFrame(ORIGIN))
    bad = mavlink.MAVLink_gps_global_origin_message(2_147_000_000, 0, 0, 0)  # latitude 214.7
    assert state.feed(_msg(bad), 0.0) == [] and state.gps_origin is None
    fix = mavlink.MAVLink_global_position_int_message(0, 0, 1_900_000_000, 0, 0, 0, 0, 0, 0)
    home = mavlink.MAVLink_home_position_message(
        914_000_000, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0
    )
    state.feed(_msg(fix), 0.0)
    state.feed(_msg(home), 0.0)
    assert state.global_position is None and state.home is None
    assert state.implausible["geodetic"] == 3
    state.feed(origin_msg(ORIGIN), 0.0)
    assert state.gps_origin == pytest.approx(ORIGIN, abs=1e-6)


def _state_with_origin(rng: np.random.Generator) -> tuple[VehicleState, MissionFrame, np.ndarray]:
    frame = MissionFrame(ORIGIN)
    spawn = rng.uniform(-100, 100, 2)
    state = VehicleState(3, frame)
    state.feed(origin_msg(frame.to_geodetic(spawn[0], spawn[1], 0.0)), 0.0)
    return state, frame, spawn


def test_readings_tagged_exactly_on_a_straight_line(rng: np.random.Generator) -> None:
    state, frame, _ = _state_with_origin(rng)
    tagger = ReadingTagger(state)
    p0, v = _line(rng)
    out = []
    for k in range(58):
        t_pos = 1000 + 33 * k
        state.feed(local_position(t_pos, p0 + v * t_pos / 1000.0, v), k * 0.033)
        out += tagger.release(k * 0.033)
        if k % 7 == 3:  # a reading stamped between this position and the next: held until then
            t_read = t_pos + int(rng.integers(1, 33))
            out += tagger.add(reading(t_read, float(k)), k * 0.033)
    assert tagger.stats.held == len(out) > 5
    assert tagger.pending == 0 and tagger.stats.extrapolated == 0
    origin = state.origin
    for r in out:
        local = p0 + v * r.time_boot_ms / 1000.0
        # Tag accuracy bound from the float32 wire encoding of LOCAL_POSITION_NED (~1e-5 m at 100 m).
        assert (r.north, r.east, r.down) == pytest.approx(
            frame.local_to_mission(origin, *local), abs=1e-4
        )
        assert r.vehicle == 3 and r.name == "FIELD"


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 1.0e30])
def test_implausible_positions_and_readings_never_reach_the_mission(
    rng: np.random.Generator, bad: float
) -> None:
    state, _, _ = _state_with_origin(rng)
    tagger = ReadingTagger(state)
    p0, v = _line(rng)
    state.feed(local_position(1000, p0, v), 0.0)
    before = state.history.samples.copy()
    for k in range(3):  # a broken position estimate: position or velocity out of bounds
        p, vel = p0.copy(), v.copy()
        (p if k < 2 else vel)[k % 3] = bad
        state.feed(local_position(1033 + 33 * k, p, vel), 0.033 * (k + 1))
    np.testing.assert_array_equal(state.history.samples, before)
    assert state.implausible["position"] == 3
    out = tagger.add(reading(1010, bad), 0.2) + tagger.add(reading(1020, 4.0), 0.2)
    state.feed(local_position(1100, p0 + v * 0.1, v), 0.21)  # a good position releases the reading
    out += tagger.release(0.21)
    assert [r.value for r in out] == [4.0] and tagger.stats.implausible == 1
    assert all(np.isfinite((r.north, r.east, r.down)).all() for r in out)


def test_readings_out_of_order_and_extrapolation(rng: np.random.Generator) -> None:
    state, frame, spawn = _state_with_origin(rng)
    tagger = ReadingTagger(state, hold_timeout=0.25)
    p0, v = _line(rng)
    for t_pos in (1000, 1100, 1033, 1066):  # positions arrive out of order
        state.feed(local_position(t_pos, p0 + v * t_pos / 1000.0, v), 1.0)
    late = tagger.add(reading(1050, 1.0), 1.0)  # older than the newest position: tagged at once
    assert len(late) == 1
    expected = frame.local_to_mission(state.origin, *(p0 + v * 1.05))
    assert (late[0].north, late[0].east, late[0].down) == pytest.approx(expected, abs=1e-4)
    assert tagger.add(reading(1120, 2.0), 1.0) == []  # newer than every position: held
    assert tagger.release(1.2) == []
    [ahead] = tagger.release(1.3)  # no position within hold_timeout: extrapolated with the velocity
    expected = frame.local_to_mission(state.origin, *(p0 + v * 1.12))
    assert (ahead.north, ahead.east, ahead.down) == pytest.approx(expected, abs=1e-3)
    assert tagger.stats.extrapolated == 1


def test_readings_without_origin_are_dropped_after_the_hold(rng: np.random.Generator) -> None:
    state = VehicleState(1, MissionFrame(ORIGIN))
    tagger = ReadingTagger(state, hold_timeout=0.25)
    state.feed(local_position(100, np.zeros(3), np.zeros(3)), 0.0)
    assert tagger.add(reading(100, 1.0), 0.0) == []
    assert tagger.release(0.5) == [] and tagger.stats.dropped == 1 and tagger.pending == 0


def test_state_mode_armed_link_events() -> None:
    state = VehicleState(1, MissionFrame(ORIGIN))
    events = state.feed(heartbeat("HOLD", armed=False), 0.0)
    assert [e.kind for e in events] == ["mode"] and state.mode == "HOLD" and not state.armed
    assert state.feed(heartbeat("HOLD", armed=True), 1.0) == [] and state.armed
    assert state.feed(heartbeat("OFFBOARD", armed=True, compid=191), 1.5) == []  # not the autopilot
    assert state.mode == "HOLD"
    assert state.check_link(3.9, timeout=3.0) is None
    lost = state.check_link(4.1, timeout=3.0)
    assert (
        lost is not None and lost.kind == "vehicle_lost" and lost.level == "warning" and state.lost
    )
    assert state.check_link(5.0, timeout=3.0) is None  # reported once
    kinds = [e.kind for e in state.feed(heartbeat("OFFBOARD", armed=True), 5.5)]
    assert kinds == ["vehicle_recovered", "mode"] and not state.lost and state.mode == "OFFBOARD"
    text = _msg(
        mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING, b"Failsafe: offboard lost")
    )
    [event] = state.feed(text, 6.0)
    assert (
        event.kind == "statustext" and "offboard lost" in event.message and event.level == "warning"
    )


def test_state_missing_items_and_origin_from_home(rng: np.random.Generator) -> None:
    frame = MissionFrame(ORIGIN)
    state = VehicleState(2, frame)
    assert state.missing() == ["heartbeat", "position", "home", "origin"]
    state.feed(heartbeat("HOLD", armed=False), 0.0)
    state.feed(local_position(10, np.zeros(3), np.zeros(3)), 0.0)
    home_local = rng.uniform(-5, 5, 3)
    home = frame.to_geodetic(20.0, 30.0, 0.0)
    state.feed(
        _msg(
            mavlink.MAVLink_home_position_message(
                round(home.latitude * 1e7),
                round(home.longitude * 1e7),
                round(home.altitude * 1e3),
                *map(float, home_local),
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
            )
        ),
        0.0,
    )
    assert state.missing() == []
    # Without GPS_GLOBAL_ORIGIN the origin is home displaced by -home.local.
    n, e, d = frame.from_geodetic(state.origin)
    assert (n, e, d) == pytest.approx(
        (20.0 - home_local[0], 30.0 - home_local[1], -home_local[2]), abs=0.02
    )


def test_telemetry_of_a_few_vehicles_equals_the_batched_build(rng: np.random.Generator) -> None:
    """Up to SCALAR_BATCH vehicles are built in plain floats; they agree with the array build."""
    from ecfleet.fleet.gcs import telemetry as tm

    frame = MissionFrame(ORIGIN)
    states = []
    for v in range(1, tm.SCALAR_BATCH + 6):
        s = VehicleState(v, frame)
        shifted = Geodetic(ORIGIN.latitude + rng.uniform(-0.01, 0.01), ORIGIN.longitude, 30.0)
        s.feed(heartbeat("OFFBOARD", True), 0.0)
        s.feed(origin_msg(shifted), 0.0)
        s.feed(local_position(100, rng.uniform(-500, 500, 3), rng.uniform(-10, 10, 3)), 0.1)
        states.append(s)
    few = tm.TelemetryBuilder(frame)._build(states[:3], 1.0)
    many = tm.TelemetryBuilder(frame)._build(states, 1.0)
    assert len(few) == 3 and len(many) == len(states) > tm.SCALAR_BATCH
    for a, b in zip(few, many[:3], strict=True):
        for name in ("north", "east", "down", "v_north", "v_east", "v_down", "altitude"):
            assert abs(getattr(a, name) - getattr(b, name)) < 1e-6, name
        assert abs(a.latitude - b.latitude) < 1e-12 and abs(a.longitude - b.longitude) < 1e-12
        assert (a.vehicle, a.time_boot_ms, a.mode, a.armed) == (
            b.vehicle,
            b.time_boot_ms,
            b.mode,
            b.armed,
        )
