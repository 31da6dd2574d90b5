#!/usr/bin/env python3
"""MAVLink 2 signing against pymavlink's own, both ways.

pymavlink plays a PX4 autopilot (system 7) with a signing key, and starts
`flowshadow run` against it with the same key and `require_signed = true`.

- pymavlink -> flowshadow: the autopilot's signed telemetry is read (nose
  east, hovering, so the wind toward the east is estimated), while unsigned
  frames and frames signed with another key, sent on the same socket with
  the nose north, are dropped: every WIND_COV says toward the east.
- flowshadow -> pymavlink: pymavlink, which rejects unsigned frames, checks
  every frame of ours; it must count good signatures and no bad ones, and
  decode HEARTBEATs and WIND_COVs from component 191.

    python3 tests/python/check_signing.py path/to/flowshadow
"""
import math
import os
import signal
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

SYS = 7
KEY = bytes(range(1, 33))


def fail(msg):
    print("FAIL:", msg)
    sys.exit(1)


def main():
    exe = sys.argv[1]
    m = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=SYS, source_component=1, dialect="ardupilotmega")
    m.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=None, link_id=3)
    # Two more senders on the same socket: one unsigned, one with another key.
    plain = mavlink2.MAVLink(m, srcSystem=SYS, srcComponent=1)
    plain.WIRE_PROTOCOL_VERSION = "2.0"
    forged = mavlink2.MAVLink(m, srcSystem=SYS, srcComponent=1)
    forged.signing.secret_key = bytes(32)
    forged.signing.sign_outgoing = True
    forged.signing.link_id = 4
    port = m.port.getsockname()[1]
    d = tempfile.mkdtemp()
    key_file = os.path.join(d, "key.hex")
    with open(key_file, "w") as f:
        f.write(KEY.hex() + "\n")
    cfg = os.path.join(d, "signed.toml")
    with open(cfg, "w") as f:
        f.write(f'[link]\nconnect = "udpout:127.0.0.1:{port}"\nsigning_key_file = "{key_file}"\nrequire_signed = true\n'
                '[service]\nnamed_values = true\n[source]\nkind = "sim"\n[sim]\nwind_ned = [0.0, 5.0]\n')
    proc = subprocess.Popen([exe, "run", "--config", cfg], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    mav = m.mav

    def settled(now):
        return t_tel is not None and now > t_tel + 2.0

    winds, heartbeats, phi1 = [], 0, []
    t0 = time.time()
    next_send = 0.0
    peer_known = False
    # The telemetry starts when flowshadow is first heard, which on a busy
    # machine can be seconds after its start: time is counted from then.
    t_tel = None
    try:
        while time.time() - t0 < (12.0 if t_tel is None else min(12.0, t_tel + 6.0)):
            msg = m.recv_match(blocking=True, timeout=0.01)
            now = time.time() - t0
            if msg is not None and msg.get_srcComponent() == 191:
                peer_known = True
                t = msg.get_type()
                if t == "HEARTBEAT":
                    heartbeats += 1
                elif t == "WIND_COV" and math.isfinite(msg.wind_x) and settled(now):
                    # From 2 s after the first telemetry on: before, the
                    # simulated array is still turning from its start-up
                    # nose north to the telemetry's.
                    winds.append(msg)
                elif t == "NAMED_VALUE_FLOAT" and msg.name == "FS_PHI1" and settled(now):
                    phi1.append(msg.value)
                elif t == "COMMAND_LONG" and msg.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                    mav.command_ack_send(msg.command, mavutil.mavlink.MAV_RESULT_ACCEPTED)
            if peer_known and now >= next_send:
                if t_tel is None:
                    t_tel = now
                next_send = now + 0.05
                ms = int(now * 1000)
                if int(now * 20) % 20 == 0:
                    mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                       mavutil.mavlink.MAV_STATE_ACTIVE)
                mav.attitude_send(ms, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
                mav.local_position_ned_send(ms, 0.0, 0.0, -20.0, 0.0, 0.0, 0.0)
                # The impostors: nose north. Taken, they would turn the wind.
                for other in (plain, forged):
                    other.attitude_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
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
    s = mav.signing
    if s.goodsig_count < 50 or s.badsig_count != 0:
        fail(f"pymavlink: {s.goodsig_count} good signatures, {s.badsig_count} bad, {s.unsigned_count} unsigned")
    if heartbeats < 4 or len(winds) < 10:
        fail(f"{heartbeats} HEARTBEATs and {len(winds)} WIND_COVs verified"
             + (" (flowshadow never heard)" if t_tel is None else f" in the {time.time() - t0 - t_tel - 2.0:.1f} s after the first 2 s of telemetry"))
    for w in winds:
        toward = math.degrees(math.atan2(w.wind_y, w.wind_x))
        if abs(toward - 90.0) > 10.0:
            fail(f"a WIND_COV toward {toward:.1f} deg: an unsigned or forged ATTITUDE was taken")
    # The airflow in the array frame shows the service's view of the nose:
    # east, so the wind toward the east blows toward the nose (0 deg); an
    # impostor's nose north would put it at 90.
    if len(phi1) < 10 or any(abs(p) > 15.0 for p in phi1):
        fail(f"FS_PHI1 {phi1}: the service took an impostor's attitude")
    if "unsigned or badly signed" not in err:
        fail(f"no word of the dropped frames in the log:\n{err}")
    print(f"OK: pymavlink verified {s.goodsig_count} signed frames of ours ({heartbeats} HEARTBEAT, "
          f"{len(winds)} WIND_COV, all toward the east), rejected {s.unsigned_count} unsigned; "
          f"ours dropped the unsigned and the forged")


if __name__ == "__main__":
    main()
