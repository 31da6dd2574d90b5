#!/usr/bin/env bash
# ArduPilot SITL (ArduCopter or ArduPlane) with flowshadow attached.
#
#   sitl/ardupilot.sh [copter|plane]        the walkthrough: boots your SITL,
#       attaches `flowshadow run` to SERIAL1, flies from SERIAL0 (copter: four
#       legs at 3-10 m/s, one with the nose 90 deg off the track; plane: four
#       GUIDED waypoints), scores our WIND_COV and ArduPilot's WIND against
#       SIM_WIND, and keeps the logs (tlogs of both links) for `flowshadow replay`.
#   sitl/ardupilot.sh find copter|plane     print the binary and its defaults
#   sitl/ardupilot.sh start copter|plane N DIR
#                                           run the SITL as instance N in DIR
#                                           (the test harness starts it so),
#                                           DIR/extra.parm over the defaults
#
# Where your SITL is: FLOWSHADOW_SITL_DIR (arducopter, arduplane, copter.parm,
# plane.parm side by side), or ARDUPILOT_DIR, a tree built with
# `./waf configure --board sitl && ./waf copter plane`.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

find_sitl() { # $1 = copter|plane; prints "BINARY DEFAULTS"
  local v="$1" bin parm
  case "$v" in copter | plane) ;; *) echo "ardupilot.sh: copter or plane, not '$v'" >&2; return 2 ;; esac
  if [ -n "${FLOWSHADOW_SITL_DIR:-}" ]; then
    bin="$FLOWSHADOW_SITL_DIR/ardu$v"
    parm="$FLOWSHADOW_SITL_DIR/$v.parm"
  elif [ -n "${ARDUPILOT_DIR:-}" ]; then
    bin="$ARDUPILOT_DIR/build/sitl/bin/ardu$v"
    if [ "$v" = copter ]; then parm="$ARDUPILOT_DIR/Tools/autotest/default_params/copter.parm"
    else parm="$ARDUPILOT_DIR/Tools/autotest/models/plane.parm"; fi
  else
    echo "ardupilot.sh: no ArduPilot SITL: set FLOWSHADOW_SITL_DIR (arducopter, arduplane, copter.parm," >&2
    echo "  plane.parm) or ARDUPILOT_DIR (a tree with build/sitl/bin/ardu$v: ./waf copter plane)" >&2
    return 3
  fi
  if [ ! -x "$bin" ] || [ ! -f "$parm" ]; then
    echo "ardupilot.sh: missing $bin or $parm" >&2
    return 3
  fi
  echo "$bin $parm"
}

case "${1:-copter}" in
  find) find_sitl "${2:?copter or plane}" ;;
  start)
    v="${2:?copter or plane}" n="${3:?instance}" dir="${4:?working folder}"
    read -r bin parm < <(find_sitl "$v")
    model="+"; [ "$v" = plane ] && model=plane
    cd "$dir" # it writes eeprom.bin, logs/ and terrain/ here
    # A test's own parameters (DIR/extra.parm) over the defaults, at boot
    # (some, like VISO_TYPE, only take effect then).
    [ -f extra.parm ] && parm="$parm,$PWD/extra.parm"
    # SERIAL0 (ground station) on tcp 5760+10N, SERIAL1 (companion) on 5762+10N.
    exec "$bin" --model "$model" --speedup 1 -w -I "$n" --defaults "$parm" \
      --home -35.363261,149.165230,584,353
    ;;
  copter | plane)
    find_sitl "$1" >/dev/null
    test="arducopter_closed_loop"; [ "$1" = plane ] && test="arduplane_closed_loop"
    cd "$here/.."
    FLOWSHADOW_SITL_KEEP=1 exec cargo test --release --test sitl "$test" -- --nocapture
    ;;
  *) sed -n 2,18p "$0"; exit 2 ;;
esac
