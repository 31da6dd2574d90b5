#!/usr/bin/env python3
"""Score flowshadow's WIND_COV in a tlog against the wind that was set.

    python3 sitl/score.py run.tlog --wind N,E [--max-dir 10] [--max-speed 1]

Reads the WIND_COV that component 191 sent, skips the first 10 s, and prints
the median and p90 direction and speed errors; exits 1 when the median
direction error exceeds --max-dir degrees or the median speed error exceeds
--max-speed m/s.
"""
import argparse
import math
import sys

from pymavlink import mavutil


def pct(v, p):
    v = sorted(v)
    return v[round((len(v) - 1) * p)] if v else float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("tlog")
    ap.add_argument("--wind", required=True)
    ap.add_argument("--max-dir", type=float, default=10.0)
    ap.add_argument("--max-speed", type=float, default=1.0)
    a = ap.parse_args()
    n, e = (float(x) for x in a.wind.split(","))
    m = mavutil.mavlink_connection(a.tlog, dialect="ardupilotmega")
    t0 = None
    dirs, spds = [], []
    while True:
        msg = m.recv_match(type="WIND_COV")
        if msg is None:
            break
        if msg.get_srcComponent() != 191:
            continue
        t = msg._timestamp
        t0 = t0 or t
        if t - t0 < 10 or not math.isfinite(msg.wind_x):
            continue
        d = math.degrees(math.atan2(msg.wind_y, msg.wind_x) - math.atan2(e, n))
        d = (d + 180) % 360 - 180
        if math.hypot(n, e) > 0.5:
            dirs.append(abs(d))
        spds.append(abs(math.hypot(msg.wind_x, msg.wind_y) - math.hypot(n, e)))
    if not spds:
        print("score: no WIND_COV from component 191 in", a.tlog)
        sys.exit(1)
    print(f"score: {len(spds)} WIND_COV; direction error median {pct(dirs, .5):.1f} p90 {pct(dirs, .9):.1f} deg; "
          f"speed error median {pct(spds, .5):.2f} p90 {pct(spds, .9):.2f} m/s")
    if (dirs and pct(dirs, .5) > a.max_dir) or pct(spds, .5) > a.max_speed:
        sys.exit(1)


if __name__ == "__main__":
    main()
