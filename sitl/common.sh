# Shared by px4.sh and ardupilot.sh.
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
out="${OUT_DIR:-$root/target/sitl}"
mkdir -p "$out"
flowshadow="${FLOWSHADOW:-$root/target/release/flowshadow}"
if [ ! -x "$flowshadow" ]; then
  (cd "$root" && cargo build --release --quiet) || { echo "cannot build flowshadow"; exit 1; }
fi
python3 -c "import pymavlink" 2>/dev/null || { echo "sitl: needs pymavlink (pip install pymavlink)"; exit 1; }
# Wind toward north, east (m/s); the default is from the west at 5 m/s.
WIND_N="${WIND_N:-0}"
WIND_E="${WIND_E:-5}"

stop() { [ -n "${fs_pid:-}" ] && kill -TERM "$fs_pid" 2>/dev/null; wait "${fs_pid:-}" 2>/dev/null; }
trap stop EXIT
