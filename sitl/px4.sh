#!/usr/bin/env bash
# PX4 SITL (the SIH quadcopter, PX4's own physics) with flowshadow attached.
#
#   sitl/px4.sh                 the walkthrough: boots your PX4 SIH, attaches
#       `flowshadow run` to the onboard link (udp 14540+i), seeds EKF2's wind
#       with MAV_CMD_EXTERNAL_WIND_ESTIMATE while landed, takes off, flies one
#       leg, lands, scores our WIND_COV as the ground-station link receives it,
#       and keeps the logs for `flowshadow replay`.
#   sitl/px4.sh find            print the px4 binary and its etc/ folder
#   sitl/px4.sh start I DIR     run PX4 SIH as instance I (0-9) in DIR (the
#                               test harness starts it so)
#
# Where your PX4 is: FLOWSHADOW_SITL_DIR (px4/bin/px4 and px4/etc), or PX4_DIR,
# a tree built with `make px4_sitl_default` (build/px4_sitl_default).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

find_px4() { # prints "BINARY ETC"
  local bin etc
  if [ -n "${FLOWSHADOW_SITL_DIR:-}" ]; then
    bin="$FLOWSHADOW_SITL_DIR/px4/bin/px4" etc="$FLOWSHADOW_SITL_DIR/px4/etc"
  elif [ -n "${PX4_DIR:-}" ]; then
    bin="$PX4_DIR/build/px4_sitl_default/bin/px4" etc="$PX4_DIR/build/px4_sitl_default/etc"
  else
    echo "px4.sh: no PX4 SITL: set FLOWSHADOW_SITL_DIR (px4/bin/px4, px4/etc) or PX4_DIR" >&2
    echo "  (a tree with build/px4_sitl_default: make px4_sitl_default)" >&2
    return 3
  fi
  if [ ! -x "$bin" ] || [ ! -d "$etc" ]; then
    echo "px4.sh: missing $bin or $etc" >&2
    return 3
  fi
  echo "$bin $etc"
}

case "${1:-fly}" in
  find) find_px4 ;;
  start)
    i="${2:?instance 0-9}" dir="${3:?working folder}"
    read -r bin etc < <(find_px4)
    # A bin folder PX4 can run from: the binary and its px4-<command> links
    # (a copy of a build may hold them as text files naming px4).
    mkdir -p "$dir/bin" "$dir/work"
    cp "$bin" "$dir/bin/px4"
    for f in "$(dirname "$bin")"/px4-*; do
      b="$(basename "$f")"
      case "$b" in *.sh) cp "$f" "$dir/bin/$b" ;; *) ln -sf px4 "$dir/bin/$b" ;; esac
    done
    cd "$dir/work"
    # Ground station: udp 18570+i (PX4 answers whoever talks first); onboard
    # (companion): PX4 sends from 14580+i to 14540+i.
    PX4_SYS_AUTOSTART=10040 PX4_SIMULATOR=sihsim exec "$dir/bin/px4" -d -i "$i" -w "$dir/work" "$etc"
    ;;
  fly)
    find_px4 >/dev/null
    cd "$here/.."
    FLOWSHADOW_SITL_KEEP=1 exec cargo test --release --test sitl px4_sih_closed_loop -- --nocapture
    ;;
  *) sed -n 2,15p "$0"; exit 2 ;;
esac
