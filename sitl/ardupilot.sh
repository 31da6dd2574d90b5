#!/usr/bin/env bash
# ArduPilot SITL: SIM_WIND_*, flowshadow on SERIAL1 (tcp 5762), a scripted
# flight from the ground-station port (tcp 5760), a tlog, and the score.
#   - a running SITL (sim_vehicle.py -v ArduCopter), or ARDUPILOT_DIR with a
#     built build/sitl/bin/arducopter.
set -eu
source "$(dirname "$0")/common.sh"
if ! ss -tln 2>/dev/null | grep -q ":5760 "; then
  bin="$ARDUPILOT_DIR/build/sitl/bin/arducopter"
  echo "starting ArduCopter SITL from $bin"
  (cd "$out" && "$bin" --model + --speedup 1 --defaults "$ARDUPILOT_DIR/Tools/autotest/default_params/copter.parm" >"$out/ardupilot.log" 2>&1 &)
  sleep 10
fi
# SIM_WIND_DIR is the direction the wind comes FROM.
python3 "$here/fly.py" --autopilot ardupilot --connect tcp:127.0.0.1:5760 --set-wind "$WIND_N,$WIND_E" --only-params
"$flowshadow" run --config "$root/config/ardupilot-sitl.toml" --sim-wind-ned "$WIND_N,$WIND_E" --record-tlog "$out/ardupilot.tlog" &
fs_pid=$!
python3 "$here/fly.py" --autopilot ardupilot --connect tcp:127.0.0.1:5760
stop
python3 "$here/score.py" "$out/ardupilot.tlog" --wind "$WIND_N,$WIND_E"
