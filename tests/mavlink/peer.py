#!/usr/bin/env python3
"""A stand-in autopilot for the MAVLink bridge's process test, speaking through pymavlink
(an implementation skyweave did not write).

Binds a UDP port on 127.0.0.1 and prints one JSON line per event on stdout:
  {"event": "listening", "port": P}
  {"event": "msg", "type": NAME, "src_system": S, "src_component": C, "from_port": P,
   "fields": {...}, ...}            every MAVLink message the bridge sent, decoded
  {"event": "bad", "error": TEXT, "from_port": P, "len": N}   bytes pymavlink refused
For SET_POSITION_TARGET_LOCAL_NED, "expected_mask" is the velocity + yaw-rate type mask
built from pymavlink's own POSITION_TARGET_TYPEMASK constants.

Once the bridge has sent something, the peer answers to where it came from (a restarted
bridge is found again): every --period-ms one datagram with LOCAL_POSITION_NED and
ATTITUDE, one with GLOBAL_POSITION_INT, and one HEARTBEAT a second, as system --sysid.
With --garbage, each newly seen bridge address first gets one datagram that is not
MAVLink; with --foreign-sysid, a LOCAL_POSITION_NED from that system (x = 999 m) goes
along each period, which the bridge must not take as its drone's pose.

Stops by itself after --max-seconds; sends only to 127.0.0.1.
"""

import argparse
import json
import select
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2


def floats(s, n):
    v = [float(x) for x in s.split(",")]
    if len(v) != n:
        raise argparse.ArgumentTypeError(f"want {n} comma-separated numbers, got {s!r}")
    return v


def say(obj):
    sys.stdout.write(json.dumps(obj, sort_keys=True) + "\n")
    sys.stdout.flush()


def velocity_yaw_rate_mask():
    m = mavlink2
    return (
        m.POSITION_TARGET_TYPEMASK_X_IGNORE
        | m.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | m.POSITION_TARGET_TYPEMASK_Z_IGNORE
        | m.POSITION_TARGET_TYPEMASK_AX_IGNORE
        | m.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | m.POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | m.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--compid", type=int, default=1)
    ap.add_argument("--local", type=lambda s: floats(s, 6), default=[10, -4, -25, 1, 2, -0.5],
                    help="LOCAL_POSITION_NED x,y,z,vx,vy,vz")
    ap.add_argument("--attitude", type=lambda s: floats(s, 3), default=[0.1, -0.2, 0.5],
                    help="ATTITUDE roll,pitch,yaw (rad)")
    ap.add_argument("--global", dest="glob", type=lambda s: floats(s, 4),
                    default=[473977419, 85455938, 488000, 25000],
                    help="GLOBAL_POSITION_INT lat,lon (1e-7 deg),alt,relative_alt (mm)")
    ap.add_argument("--period-ms", type=int, default=50)
    ap.add_argument("--garbage", action="store_true")
    ap.add_argument("--foreign-sysid", type=int, default=0)
    ap.add_argument("--max-seconds", type=float, default=120.0)
    a = ap.parse_args()

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    say({"event": "listening", "port": sock.getsockname()[1]})

    us = mavlink2.MAVLink(None, srcSystem=a.sysid, srcComponent=a.compid)
    foreign = mavlink2.MAVLink(None, srcSystem=a.foreign_sysid or 7, srcComponent=1)
    started = time.monotonic()
    target = None
    seen = set()
    next_send = 0.0
    next_heartbeat = 0.0
    mask = velocity_yaw_rate_mask()

    def boot_ms():
        return int((time.monotonic() - started) * 1000) & 0xFFFFFFFF

    while time.monotonic() - started < a.max_seconds:
        now = time.monotonic()
        wait = max(0.0, min(next_send, next_heartbeat) - now) if target else 0.5
        ready, _, _ = select.select([sock], [], [], wait)
        if ready:
            data, addr = sock.recvfrom(65536)
            if addr[0] != "127.0.0.1":
                continue
            # One parser per datagram: the bridge sends whole frames in each one.
            parser = mavlink2.MAVLink(None)
            try:
                msgs = parser.parse_buffer(data) or []
            except Exception as e:  # pymavlink raises MAVError (and others) on bad bytes
                say({"event": "bad", "error": str(e), "from_port": addr[1], "len": len(data)})
                msgs = []
            for m in msgs:
                fields = {k: v for k, v in m.to_dict().items() if k != "mavpackettype"}
                line = {
                    "event": "msg",
                    "type": m.get_type(),
                    "id": m.get_msgId(),
                    "src_system": m.get_srcSystem(),
                    "src_component": m.get_srcComponent(),
                    "seq": m.get_seq(),
                    "from_port": addr[1],
                    "fields": fields,
                }
                if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    line["expected_mask"] = mask
                    line["frame_local_ned"] = mavlink2.MAV_FRAME_LOCAL_NED
                if m.get_type() == "HEARTBEAT":
                    line["gcs"] = mavlink2.MAV_TYPE_GCS
                    line["autopilot_invalid"] = mavlink2.MAV_AUTOPILOT_INVALID
                say(line)
            if msgs:
                if addr not in seen:
                    seen.add(addr)
                    if a.garbage:
                        sock.sendto(b"\x00\x01 not mavlink at all \xfe\xfd\xff", addr)
                        say({"event": "sent_garbage", "to_port": addr[1]})
                target = addr
        if target is None:
            continue
        now = time.monotonic()
        if now >= next_heartbeat:
            hb = us.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                     0, 0, mavlink2.MAV_STATE_ACTIVE)
            sock.sendto(hb.pack(us), target)
            next_heartbeat = now + 1.0
        if now >= next_send:
            t = boot_ms()
            x, y, z, vx, vy, vz = a.local
            roll, pitch, yaw = a.attitude
            both = us.local_position_ned_encode(t, x, y, z, vx, vy, vz).pack(us)
            both += us.attitude_encode(t, roll, pitch, yaw, 0.0, 0.0, 0.0).pack(us)
            sock.sendto(both, target)
            lat, lon, alt, rel = (int(v) for v in a.glob)
            g = us.global_position_int_encode(t, lat, lon, alt, rel, 0, 0, 0, 0)
            sock.sendto(g.pack(us), target)
            if a.foreign_sysid:
                f = foreign.local_position_ned_encode(t, 999.0, 999.0, -999.0, 0, 0, 0)
                sock.sendto(f.pack(foreign), target)
            next_send = now + a.period_ms / 1000.0


if __name__ == "__main__":
    main()
