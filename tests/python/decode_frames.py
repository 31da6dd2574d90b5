#!/usr/bin/env python3
"""Decode a file of MAVLink 2 frames with pymavlink (ardupilotmega) and
print each message's fields as one JSON object per line, NaN as null.

    python3 tests/python/decode_frames.py frames.bin
"""
import json
import math
import os
import sys

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402


def clean(v):
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, (list, tuple)):
        return [clean(x) for x in v]
    return v


def main():
    data = open(sys.argv[1], "rb").read()
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = False
    msgs = mav.parse_buffer(data) or []
    for m in msgs:
        d = {k: clean(v) for k, v in m.to_dict().items()}
        print(json.dumps(d))
    print("OK: %d messages" % len(msgs))


if __name__ == "__main__":
    main()
