#!/usr/bin/env python3
"""Fly a scripted pattern on a PX4 or ArduPilot SITL with pymavlink.

    python3 sitl/fly.py --autopilot ardupilot --connect tcp:127.0.0.1:5760 [--set-wind N,E] [--only-params]

--set-wind sets the simulated wind (toward north, east, m/s):
  ArduPilot: SIM_WIND_SPD and SIM_WIND_DIR (the direction it comes FROM), SIM_WIND_T=1, SIM_WIND_TURB=0;
  PX4 SIH:   SIH_WIND_N and SIH_WIND_E (newer trees only; a missing parameter is reported).
The flight: arm, take off to 15 m, legs N 5 m/s, E 7 m/s, SW 3 m/s, W 6 m/s
(12 s each, 5 s hovers between), land.
"""
import argparse
import math
import sys
import time

from pymavlink import mavutil

LEGS = [(0, 5.0), (90, 7.0), (225, 3.0), (270, 6.0)]


def set_param(m, name, value):
    m.mav.param_set_send(m.target_system, m.target_component, name.encode(), float(value),
                         mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    t0 = time.time()
    while time.time() - t0 < 3:
        p = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if p is not None and p.param_id == name:
            print(f"fly: {name} = {p.param_value}")
            return True
    print(f"fly: no PARAM_VALUE for {name}: this autopilot may not have it")
    return False


def set_wind(m, autopilot, n, e):
    speed = math.hypot(n, e)
    frm = (math.degrees(math.atan2(e, n)) + 180.0) % 360.0
    if autopilot == "ardupilot":
        set_param(m, "SIM_WIND_T", 1)
        set_param(m, "SIM_WIND_TURB", 0)
        set_param(m, "SIM_WIND_DIR", frm)
        set_param(m, "SIM_WIND_SPD", speed)
    else:
        ok = set_param(m, "SIH_WIND_N", n) and set_param(m, "SIH_WIND_E", e)
        if not ok and speed > 0:
            print("fly: this SIH has no wind parameters; run the check with WIND_N=0 WIND_E=0")
            sys.exit(2)


def command(m, cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    m.mav.command_long_send(m.target_system, m.target_component, cmd, 0, *p)
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    print(f"fly: command {cmd} -> {ack.result if ack else 'no ack'}")


def velocity(m, vn, ve, seconds):
    mask = 0b0000111111000111  # velocity only
    t0 = time.time()
    while time.time() - t0 < seconds:
        m.mav.set_position_target_local_ned_send(0, m.target_system, m.target_component,
                                                 mavutil.mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                 0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0)
        time.sleep(0.1)
        m.recv_match(blocking=False)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--set-wind")
    ap.add_argument("--only-params", action="store_true")
    a = ap.parse_args()
    m = mavutil.mavlink_connection(a.connect, source_system=255, source_component=190)
    m.wait_heartbeat(timeout=30)
    print(f"fly: heartbeat from system {m.target_system}")
    if a.set_wind:
        n, e = (float(x) for x in a.set_wind.split(","))
        set_wind(m, a.autopilot, n, e)
    if a.only_params:
        return
    if a.autopilot == "ardupilot":
        m.set_mode("GUIDED")
    command(m, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    command(m, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), 15)
    time.sleep(15)
    if a.autopilot == "px4":
        # Offboard needs a stream of setpoints first.
        velocity(m, 0, 0, 1)
        # PX4's custom_mode carries the main mode in bits 16-23: OFFBOARD is 6.
        m.mav.set_mode_send(m.target_system, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16)
    for course, speed in LEGS:
        c = math.radians(course)
        velocity(m, speed * math.cos(c), speed * math.sin(c), 12)
        velocity(m, 0, 0, 5)
    if a.autopilot == "ardupilot":
        m.set_mode("LAND")
    else:
        command(m, mavutil.mavlink.MAV_CMD_NAV_LAND)
    time.sleep(20)


if __name__ == "__main__":
    main()
