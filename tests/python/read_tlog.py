#!/usr/bin/env python3
"""pymavlink reads a tlog `flowshadow replay --out` wrote.

    python3 tests/python/read_tlog.py out.tlog EXPECTED_WIND_COV_FROM_191

Checks that every record decodes in time order, counts our WIND_COV
(component 191) against the expected number, and checks their fields.
"""
import math
import sys

from pymavlink import mavutil


def main():
    path, expected = sys.argv[1], int(sys.argv[2])
    m = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    ours, total, last = 0, 0, 0.0
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        total += 1
        t = msg._timestamp
        if t + 1e-6 < last:
            print(f"FAIL: time goes back at record {total}")
            sys.exit(1)
        last = t
        if msg.get_type() == "WIND_COV" and msg.get_srcComponent() == 191:
            ours += 1
            if not (math.isfinite(msg.wind_x) and math.isfinite(msg.wind_y) and math.isnan(msg.wind_z)):
                print(f"FAIL: WIND_COV fields {msg}")
                sys.exit(1)
    if ours != expected:
        print(f"FAIL: {ours} WIND_COV from component 191, expected {expected}")
        sys.exit(1)
    print(f"OK: {total} records, {ours} of our WIND_COV")


if __name__ == "__main__":
    main()
