#!/usr/bin/env python3
"""Count the messages in a MAVLink .tlog per type, independently of flowshadow.

This is the cross-check behind the exact counts hard-coded in tests/tlog.rs.
It uses pymavlink (`pip install pymavlink`), which reads the tlog layout
(an 8-byte big-endian microsecond timestamp before each frame) natively.

    python3 tests/python/count_tlog.py tests/fixtures/*.tlog

Prints, per file: the total, the count per message type (sorted by name), the
count of BAD_DATA (frames pymavlink could not decode or check: bad CRC,
unknown message id, garbage), the count per (sysid, compid), the MAVLink 1 /
MAVLink 2 / signed split, the first and last timestamps, and the mean WIND
speed and direction over the last half of the WIND messages (a check that
the decoded values agree too). The timestamps
are taken from the raw 8 bytes of the first and last records (a float of
UNIX seconds, as pymavlink gives, cannot hold every microsecond).

Note: a frame whose message id pymavlink's dialect does not know comes out
as UNKNOWN_<id> (pymavlink cannot check its CRC, having no CRC_EXTRA for it)
or as BAD_DATA, depending on the version; older versions dropped it. So a
disagreement on unknown ids must be checked by hand against the raw bytes.
With pymavlink 2.4.50, LINK_NODE_STATUS (8), TIME_ESTIMATE_TO_TARGET (380),
EVENT (410), CURRENT_EVENT_SEQUENCE (411) and CURRENT_MODE (436) are
UNKNOWN_<id>; the MAVLink definitions bundled with the Rust mavlink 0.21
crate have them in common.xml, so flowshadow decodes and CRC-checks them.
"""

import collections
import json
import os
import struct
import sys

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402


def raw_first_last_timestamps(path):
    """First and last record timestamps (us), walking the frame lengths."""
    with open(path, "rb") as f:
        data = f.read()
    i = 0
    first = last = None
    while i + 10 <= len(data):
        (t,) = struct.unpack(">Q", data[i : i + 8])
        magic, length = data[i + 8], data[i + 9]
        if magic == 0xFD:
            flags = data[i + 10] if i + 10 < len(data) else 0
            size = 12 + length + (13 if flags & 1 else 0)
        elif magic == 0xFE:
            size = 8 + length
        else:
            return None, None  # not a clean file: do not guess
        if i + 8 + size > len(data):
            break
        first = t if first is None else first
        last = t
        i += 8 + size
    return first, last


def count(path):
    conn = mavutil.mavlink_connection(path, dialect="ardupilotmega", robust_parsing=True)
    types = collections.Counter()
    sources = collections.Counter()
    versions = collections.Counter()
    bad = 0
    wind = []  # (speed, direction) of WIND, a check of the decoded values
    while True:
        msg = conn.recv_match(blocking=False)
        if msg is None:
            break
        name = msg.get_type()
        if name == "BAD_DATA":
            bad += 1
            continue
        types[name] += 1
        if name == "WIND":
            wind.append((msg.speed, msg.direction))
        # Sender from the raw header: pymavlink leaves it 0/0 on UNKNOWN_<id>.
        raw = bytes(msg.get_msgbuf())
        if raw[0] == 0xFE:
            sources["%d/%d" % (raw[3], raw[4])] += 1
        else:
            sources["%d/%d" % (raw[5], raw[6])] += 1
        if raw[0] == 0xFE:
            versions["v1"] += 1
        elif raw[2] & 1:
            versions["v2 signed"] += 1
        else:
            versions["v2"] += 1
    first, last = raw_first_last_timestamps(path)
    half = wind[len(wind) // 2 :]
    return {
        "file": os.path.basename(path),
        "total": sum(types.values()),
        "bad_data": bad,
        "types": dict(sorted(types.items())),
        "sources": dict(sorted(sources.items())),
        "versions": dict(sorted(versions.items())),
        "first_time_us": first,
        "last_time_us": last,
        # Means over the last half of the WIND messages (none: null).
        "wind_last_half_mean_speed": sum(w[0] for w in half) / len(half) if half else None,
        "wind_last_half_mean_direction": sum(w[1] for w in half) / len(half) if half else None,
    }


def main(argv):
    if len(argv) < 2:
        print(__doc__)
        return 2
    for path in argv[1:]:
        print(json.dumps(count(path), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
