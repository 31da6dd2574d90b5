#!/usr/bin/env bash
# PX4 SITL (SIH): wind, flowshadow on the onboard link, a scripted flight,
# a tlog, and the estimates scored against the set wind.
#   - a running PX4 (make px4_sitl sihsim_quadx, or px4_sitl_sih on newer
#     trees), or PX4_DIR pointing at a tree where it is built;
#   - only the newer SIH has wind parameters (SIH_WIND_N / SIH_WIND_E);
#     on older trees the SIH has no wind and the check uses WIND_N=WIND_E=0.
set -eu
source "$(dirname "$0")/common.sh"
if ! ss -uln 2>/dev/null | grep -q ":14580 "; then
  # make px4_sitl sihsim_quadx builds px4_sitl_default; newer trees' make px4_sitl_sih builds px4_sitl_sih.
  for b in px4_sitl_sih px4_sitl_default; do
    [ -x "$PX4_DIR/build/$b/bin/px4" ] && { build="$PX4_DIR/build/$b"; break; }
  done
  bin="$build/bin/px4"
  echo "starting PX4 from $bin (SIH quad)"
  (cd "$build" && PX4_SYS_AUTOSTART=10040 PX4_SIM_MODEL=sihsim_quadx "$bin" -d >"$out/px4.log" 2>&1 &)
  sleep 15
fi
python3 "$here/fly.py" --autopilot px4 --connect udpin:0.0.0.0:14550 --set-wind "$WIND_N,$WIND_E" --only-params
"$flowshadow" run --config "$root/config/px4-sitl.toml" --sim-wind-ned "$WIND_N,$WIND_E" --record-tlog "$out/px4.tlog" &
fs_pid=$!
python3 "$here/fly.py" --autopilot px4 --connect udpin:0.0.0.0:14550
stop
python3 "$here/score.py" "$out/px4.tlog" --wind "$WIND_N,$WIND_E"
