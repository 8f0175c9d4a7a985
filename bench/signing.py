"""Cost of MAVLink 2 signing in the codec: encode + decode per frame, signed against unsigned.

Run: ``.venv/bin/python bench/signing.py [--frames N] [--repeats R]``. Both variants run
interleaved on the same machine, so the ratio holds on a loaded host; absolute microseconds do not.
"""

from __future__ import annotations

import argparse
import time

from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.signing import KEY_BYTES, MessageSigning


def setpoint() -> Message:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        1000, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09F8, 10.0, -5.0, -12.0, 0, 0, 0, 0, 0, 0, 0, 0
    )


def round_trip(frames: int, signed: bool) -> float:
    """Seconds to encode ``frames`` setpoints and decode them on the other side."""
    key = bytes(range(KEY_BYTES))
    tx = MavlinkCodec(245, 190, MessageSigning(key, time.time).link(0) if signed else None)
    rx = MavlinkCodec(1, 1, MessageSigning(key, time.time).link(0) if signed else None)
    msg = setpoint()
    t0 = time.perf_counter()
    for _ in range(frames):
        rx.feed_datagram(tx.encode(msg))
    elapsed = time.perf_counter() - t0
    assert rx.stats.messages_in == frames
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    plain, signed = [], []
    for _ in range(args.repeats):
        plain.append(round_trip(args.frames, signed=False))
        signed.append(round_trip(args.frames, signed=True))
    p, s = min(plain) / args.frames * 1e6, min(signed) / args.frames * 1e6
    print(f"unsigned  {p:7.2f} us per frame (encode + decode, best of {args.repeats})")
    print(f"signed    {s:7.2f} us per frame")
    print(f"ratio     {s / p:7.3f} (signed / unsigned)")


if __name__ == "__main__":
    main()
