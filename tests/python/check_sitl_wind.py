#!/usr/bin/env python3
"""pymavlink reads the ground-station link of a SITL flight (a tlog the test
harness wrote) and checks our wind messages there.

    python3 tests/python/check_sitl_wind.py gcs.tlog SYSID FROM_DEG T_FROM T_TO

Between T_FROM and T_TO (UNIX seconds): our WIND (component 191) says where
the wind comes FROM within 5 deg (median) of FROM_DEG, with speed_z NaN, and
each agrees with our WIND_COV of the same moment (toward = FROM + 180).
Prints one line: OK: ... or FAIL: ...
"""
import math
import sys

from pymavlink import mavutil


def diff(a, b):
    d = (a - b) % 360.0
    return min(d, 360.0 - d)


def main():
    path, sysid, frm, t0, t1 = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
    m = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    winds, pairs, last_cov = [], [], None
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        if msg.get_srcSystem() != sysid or msg.get_srcComponent() != 191:
            continue
        if not (t0 <= msg._timestamp <= t1):
            continue
        if msg.get_type() == "WIND_COV" and math.isfinite(msg.wind_x):
            last_cov = math.degrees(math.atan2(msg.wind_y, msg.wind_x))
        elif msg.get_type() == "WIND":
            if not math.isnan(msg.speed_z):
                print(f"FAIL: WIND speed_z {msg.speed_z}, not NaN")
                sys.exit(1)
            winds.append(diff(msg.direction, frm))
            if last_cov is not None:
                pairs.append(diff(msg.direction, last_cov + 180.0))
    if not winds:
        print("FAIL: no WIND from component 191")
        sys.exit(1)
    winds.sort()
    med = winds[len(winds) // 2]
    worst_pair = max(pairs) if pairs else float("nan")
    line = (f"{len(winds)} WIND from component 191: direction FROM median error {med:.1f} deg "
            f"against SIM_WIND_DIR {frm:.0f}; largest WIND/WIND_COV disagreement {worst_pair:.2f} deg")
    if med > 5.0 or not (worst_pair <= 1.0):
        print("FAIL: " + line)
        sys.exit(1)
    print("OK: " + line)


if __name__ == "__main__":
    main()
