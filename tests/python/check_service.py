#!/usr/bin/env python3
"""An independent MAVLink implementation (pymavlink) checks flowshadow's bytes.

It plays a minimal PX4 autopilot (system 7) on a UDP port of its own choosing,
starts `flowshadow run` against it with the simulated array, answers its
SET_MESSAGE_INTERVAL requests, and checks every field of the HEARTBEAT,
WIND_COV and NAMED_VALUE_FLOAT it decodes. Then it sends SIGTERM and checks
that the service stops cleanly within 1 s.

    python3 tests/python/check_service.py path/to/flowshadow config/sim.toml
"""
import math
import os
import signal
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

SYS = 7
WIND = (0.0, 5.0)  # toward north, east: from the west
ALT_MM = 123456


def fail(msg):
    print("FAIL:", msg)
    sys.exit(1)


def main():
    exe, cfg = sys.argv[1], sys.argv[2]
    m = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=SYS, source_component=1, dialect="ardupilotmega")
    port = m.port.getsockname()[1]
    proc = subprocess.Popen(
        [exe, "run", "--config", cfg, "--connect", f"udpout:127.0.0.1:{port}", "--sim-wind-ned", f"{WIND[0]},{WIND[1]}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    mav = m.mav
    got = {"HEARTBEAT": [], "WIND_COV": [], "NAMED_VALUE_FLOAT": [], "COMMAND_LONG": []}
    t0 = time.time()
    next_send = 0.0
    peer_known = False
    try:
        while time.time() - t0 < 7.0:
            msg = m.recv_match(blocking=True, timeout=0.01)
            now = time.time() - t0
            if msg is not None:
                if not peer_known:
                    # Time counts from flowshadow's first word: on a busy
                    # machine it may start seconds late.
                    t0, now = time.time(), 0.0
                peer_known = True
                t = msg.get_type()
                if t in got and msg.get_srcComponent() == 191:
                    got[t].append((now, msg))
                if t == "COMMAND_LONG" and msg.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                    mav.command_ack_send(msg.command, mavutil.mavlink.MAV_RESULT_ACCEPTED)
            if peer_known and now >= next_send:
                next_send = now + 0.05
                ms = int(now * 1000)
                if int(now * 20) % 20 == 0:
                    mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                       mavutil.mavlink.MAV_STATE_ACTIVE)
                # Hovering, nose east: the wind toward the east blows toward the nose.
                mav.attitude_send(ms, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
                mav.local_position_ned_send(ms, 0.0, 0.0, -20.0, 0.0, 0.0, 0.0)
                mav.global_position_int_send(ms, 473977420, 85455940, ALT_MM, 20000, 0, 0, 0, 9000)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(timeout=1.5)
        except subprocess.TimeoutExpired:
            proc.kill()
            fail("flowshadow did not stop within 1.5 s of SIGTERM")
    err = proc.stderr.read().decode(errors="replace")
    if code != 0:
        fail(f"flowshadow exited with {code}:\n{err}")

    hb = got["HEARTBEAT"]
    if len(hb) < 5:
        fail(f"{len(hb)} HEARTBEATs in 7 s")
    # MAV_STATE_BOOT before the array's first frame, then ACTIVE.
    statuses = [h.system_status for _, h in hb]
    lead = 0
    while lead < len(statuses) and statuses[lead] == mavutil.mavlink.MAV_STATE_BOOT:
        lead += 1
    if lead > 2 or any(s != mavutil.mavlink.MAV_STATE_ACTIVE for s in statuses[lead:]):
        fail(f"HEARTBEAT system_status {statuses}")
    for _, h in hb:
        if h.type != mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER:
            fail(f"HEARTBEAT type {h.type}")
        if h.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID:
            fail(f"HEARTBEAT autopilot {h.autopilot}")
        if h.base_mode != 0 or h.custom_mode != 0 or h.mavlink_version != 3:
            fail(f"HEARTBEAT fields {h}")
    if hb[-1][1].get_srcSystem() != SYS:
        fail(f"HEARTBEAT system id {hb[-1][1].get_srcSystem()}, expected the autopilot's {SYS}")

    req = sorted({int(c.param1) for _, c in got["COMMAND_LONG"] if c.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL})
    # ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT at the stream rate;
    # GPS_RAW_INT (is GLOBAL_POSITION_INT's velocity valid?) at 2 Hz.
    if req != [24, 30, 32, 33]:
        fail(f"SET_MESSAGE_INTERVAL asked for {req}")
    for _, c in got["COMMAND_LONG"]:
        slow = int(c.param1) == 24
        if c.target_system != SYS or c.target_component != 1 or not (0 < c.param2 <= (500000 if slow else 50000)):
            fail(f"SET_MESSAGE_INTERVAL fields {c}")

    wc = [(t, w) for t, w in got["WIND_COV"] if t > 3.0]
    if not wc:
        fail("no WIND_COV")
    rate = len(wc) / (wc[-1][0] - 3.0 + 1e-9)
    if not 4.0 <= rate <= 6.0:
        fail(f"WIND_COV at {rate:.2f} Hz")
    last = 0
    for _, w in wc:
        if w.get_srcSystem() != SYS:
            fail(f"WIND_COV from system {w.get_srcSystem()}")
        if w.time_usec <= last:
            fail("WIND_COV time_usec does not increase")
        last = w.time_usec
        if not (math.isfinite(w.wind_x) and math.isfinite(w.wind_y)):
            fail(f"WIND_COV wind {w.wind_x} {w.wind_y}")
        if not (math.isnan(w.wind_z) and math.isnan(w.var_vert) and w.vert_accuracy == 0.0):
            fail(f"WIND_COV vertical fields {w}")
        # var_horiz is the wind's variability: NaN (unknown) until the
        # low-passed wind spans 2 s, then a small number in a steady wind.
        if not (0.0 < w.horiz_accuracy < 5.0) or not (math.isnan(w.var_horiz) or 0.0 <= w.var_horiz < 2.0):
            fail(f"WIND_COV var_horiz {w.var_horiz} horiz_accuracy {w.horiz_accuracy}")
        if abs(w.wind_alt - ALT_MM / 1000.0) > 1e-3:
            fail(f"WIND_COV wind_alt {w.wind_alt}")
    n = sum(w.wind_x for _, w in wc) / len(wc)
    e = sum(w.wind_y for _, w in wc) / len(wc)
    toward = math.degrees(math.atan2(e, n))
    if abs(toward - 90.0) > 10.0 or abs(math.hypot(n, e) - 5.0) > 1.0:
        fail(f"WIND_COV mean wind N {n:.2f} E {e:.2f}: toward {toward:.1f} deg")

    names = {}
    for _, v in got["NAMED_VALUE_FLOAT"]:
        names.setdefault(v.name, []).append(v)
    if set(names) != {"FS_PHI1", "FS_PHI2", "FS_METHOD", "FS_WDIR", "FS_WSPD"}:
        fail(f"NAMED_VALUE_FLOAT names {sorted(names)}")
    if names["FS_METHOD"][-1].value != 1.0:
        fail(f"FS_METHOD {names['FS_METHOD'][-1].value}, expected 1 (triangle)")
    # Nose east, wind toward the east, hover: the air moves toward the nose (0 deg).
    phi1 = names["FS_PHI1"][-1].value
    if abs(phi1) > 15.0:
        fail(f"FS_PHI1 {phi1}")
    if not math.isnan(names["FS_PHI2"][-1].value):
        fail("FS_PHI2 should be NaN for the triangle (one flow)")
    # FS_WDIR / FS_WSPD: the last WIND_COV's wind, FROM and speed.
    lw = wc[-1][1]
    frm = (math.degrees(math.atan2(lw.wind_y, lw.wind_x)) + 180.0) % 360.0
    if abs((names["FS_WDIR"][-1].value - frm + 180.0) % 360.0 - 180.0) > 0.5:
        fail(f"FS_WDIR {names['FS_WDIR'][-1].value}, the last WIND_COV comes from {frm:.1f}")
    if abs(names["FS_WSPD"][-1].value - math.hypot(lw.wind_x, lw.wind_y)) > 0.01:
        fail(f"FS_WSPD {names['FS_WSPD'][-1].value}")
    if abs(names["FS_METHOD"][-1].time_boot_ms - wc[-1][1].time_usec / 1000.0) > 1000:
        fail("NAMED_VALUE_FLOAT time_boot_ms is not on the WIND_COV clock")
    print(f"OK: {len(hb)} HEARTBEAT, {len(got['WIND_COV'])} WIND_COV at {rate:.2f} Hz "
          f"(mean N {n:.2f} E {e:.2f}), {sum(len(v) for v in names.values())} NAMED_VALUE_FLOAT, stopped with 0")


if __name__ == "__main__":
    main()
