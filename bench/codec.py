"""Per-frame cost of MAVLink 2 decoding and encoding: pymavlink's path against the codec's.

Run: ``.venv/bin/python bench/codec.py [--frames N] [--repeats R] [--json]``. For each message type,
decoding is pymavlink's ``MAVLink.decode`` of one frame (what the codec called per frame) against
``MavlinkCodec.feed_datagram`` of the same frame (the whole codec call: framing, CRC, message);
encoding is ``msg.pack`` plus the sequence step against ``MavlinkCodec.encode``, and once more
signed (the timestamp set per frame, as the codec does) for the setpoint the fleet sends. The two sides run
interleaved in short runs timed on this thread's CPU clock, best of R, so the ratio holds on a
loaded host; absolute microseconds do not.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.signing import KEY_BYTES, MessageSigning

M = mavlink


def messages() -> list[Message]:
    """One message of each benchmarked type, with the values our simulator and fleet send."""
    return [
        M.MAVLink_local_position_ned_message(123456, 10.5, -20.25, -30.0, 1.5, -0.5, 0.25),
        M.MAVLink_named_value_float_message(123456, b"FIELD", 0.75),
        M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 157, 393216, M.MAV_STATE_ACTIVE, 3
        ),
        M.MAVLink_set_position_target_local_ned_message(
            1000, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x09F8, 10.0, -5.0, -12.0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_IN_AIR),
        M.MAVLink_battery_status_message(
            0, 0, 0, 2500, [16000] + [65535] * 9, 1200, 500, -1, 87, 0, 1, [0, 0, 0, 0], 0, 0
        ),
    ]


def per_call(fn: Callable[[], object], frames: int) -> float:
    """CPU seconds of this thread per call of ``fn`` over ``frames`` calls."""
    t0 = time.thread_time()
    for _ in range(frames):
        fn()
    return (time.thread_time() - t0) / frames


def compare(msg: Message, frames: int, repeats: int) -> tuple[float, float, float, float]:
    """Best-of-``repeats`` microseconds: (pymavlink decode, codec decode, pymavlink encode, codec encode)."""
    frame = MavlinkCodec(1, 1).encode(msg)
    parser, rx = M.MAVLink(None), MavlinkCodec(255, 190)
    tx = M.MAVLink(None, srcSystem=1, srcComponent=1)
    codec = MavlinkCodec(1, 1)

    def pymavlink_encode() -> None:
        msg.pack(tx)
        tx.seq = (tx.seq + 1) % 256

    best = [float("inf")] * 4
    for _ in range(repeats):
        runs = (
            lambda: parser.decode(bytearray(frame)),
            lambda: rx.feed_datagram(frame),
            pymavlink_encode,
            lambda: codec.encode(msg),
        )
        for i, fn in enumerate(runs):
            best[i] = min(best[i], per_call(fn, frames) * 1e6)
    assert rx.stats.messages_in == repeats * frames and rx.stats.bad_frames == 0
    return best[0], best[1], best[2], best[3]


def compare_signed_encode(msg: Message, frames: int, repeats: int) -> tuple[float, float]:
    """Best-of-``repeats`` microseconds of a signed encode: (pymavlink, codec)."""
    key = bytes(range(KEY_BYTES))
    theirs, ours = (MessageSigning(key, time.time).link(0) for _ in range(2))
    tx = M.MAVLink(None, srcSystem=1, srcComponent=1)
    tx.signing.secret_key, tx.signing.link_id, tx.signing.sign_outgoing = key, 0, True
    codec = MavlinkCodec(1, 1, ours)

    def pymavlink_encode() -> None:
        tx.signing.timestamp = theirs.next_timestamp()
        msg.pack(tx)
        tx.seq = (tx.seq + 1) % 256

    best = [float("inf")] * 2
    for _ in range(repeats):
        for i, fn in enumerate((pymavlink_encode, lambda: codec.encode(msg))):
            best[i] = min(best[i], per_call(fn, frames) * 1e6)
    return best[0], best[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=2000, help="calls per timed run")
    parser.add_argument("--repeats", type=int, default=25, help="timed runs per variant")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    rows = {}
    for msg in messages():
        dp, dc, ep, ec = compare(msg, args.frames, args.repeats)
        rows[msg.get_type()] = {
            "decode_us": {"pymavlink": dp, "codec": dc, "ratio": dp / dc},
            "encode_us": {"pymavlink": ep, "codec": ec, "ratio": ep / ec},
        }
    setpoint = messages()[3]
    ep, ec = compare_signed_encode(setpoint, args.frames, args.repeats)
    rows[setpoint.get_type() + " signed"] = {
        "encode_us": {"pymavlink": ep, "codec": ec, "ratio": ep / ec}
    }
    if args.json:
        print(json.dumps(rows))
        return
    print(f"{'message':30s} {'decode us: pymavlink':>20s} {'codec':>6s} {'ratio':>5s}", end="")
    print(f" {'encode us: pymavlink':>21s} {'codec':>6s} {'ratio':>5s}")
    for name, row in rows.items():
        e = row["encode_us"]
        if "decode_us" in row:
            d = row["decode_us"]
            print(f"{name:30s} {d['pymavlink']:20.2f} {d['codec']:6.2f} {d['ratio']:5.2f}", end="")
        else:  # a signed frame decodes once (a second time is a replay)
            print(f"{name:30s} {'-':>20s} {'-':>6s} {'-':>5s}", end="")
        print(f" {e['pymavlink']:21.2f} {e['codec']:6.2f} {e['ratio']:5.2f}")


if __name__ == "__main__":
    main()
