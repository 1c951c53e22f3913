#!/usr/bin/env bash
# Start N ArduCopter SITL instances for `swarmcore run --config
# configs/sitl/ardupilot-3.toml` (not run by CI; needs an ArduPilot build).
#
# Instance I (0-based): sysid I+1 (MAV_SYSID / SYSID_THISMAV), home 9 m
# east per instance of CMAC (so every vehicle has its own EKF origin), and
# SERIAL0 as a UDP client to 127.0.0.1:$((BASE_PORT + I)) -- the commander
# listens there (udpin) and answers from the same socket, as SITL requires.
#
#   sitl/ardupilot.sh [N=3]
#
# Environment:
#   ARDUCOPTER   the arducopter SITL binary (default: `arducopter` on PATH,
#                else $ARDUPILOT_HOME/build/sitl/bin/arducopter)
#   SIM_VEHICLE  use sim_vehicle.py instead of the binary (set to its path)
#   BASE_PORT    first GCS port (default 14550)
#   SPEEDUP      SITL --speedup (default 1)
#   WORKDIR      where each instance keeps its eeprom/logs (default /tmp/swarmcore-ap)
#
# Recommended for a commander crash (docs/PROTOCOL.md): FS_GCS_ENABLE=1 (RTL
# about 5 s after the last GCS heartbeat from MAV_GCS_SYSID 255).
set -euo pipefail
N="${1:-3}"
BASE_PORT="${BASE_PORT:-14550}"
SPEEDUP="${SPEEDUP:-1}"
WORKDIR="${WORKDIR:-/tmp/swarmcore-ap}"
HOME_LAT=-35.363261
HOME_LON=149.165230
HOME_ALT=584
# 9 m east at this latitude, in degrees of longitude.
DLON=0.0000990

BIN="${ARDUCOPTER:-}"
if [[ -z "${SIM_VEHICLE:-}" && -z "$BIN" ]]; then
  if command -v arducopter >/dev/null 2>&1; then
    BIN="$(command -v arducopter)"
  elif [[ -n "${ARDUPILOT_HOME:-}" && -x "$ARDUPILOT_HOME/build/sitl/bin/arducopter" ]]; then
    BIN="$ARDUPILOT_HOME/build/sitl/bin/arducopter"
  else
    echo "arducopter SITL not found: set ARDUCOPTER, ARDUPILOT_HOME or SIM_VEHICLE" >&2
    exit 1
  fi
fi

pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap cleanup EXIT INT TERM

for ((i = 0; i < N; i++)); do
  dir="$WORKDIR/$i"
  mkdir -p "$dir"
  lon=$(awk -v a="$HOME_LON" -v d="$DLON" -v i="$i" 'BEGIN { printf "%.7f", a + d * i }')
  port=$((BASE_PORT + i))
  sysid=$((i + 1))
  # The sysid is a parameter: give it through a defaults file per instance.
  parm="$dir/swarmcore.parm"
  printf 'SYSID_THISMAV %d\nMAV_SYSID %d\n' "$sysid" "$sysid" > "$parm"
  if [[ -n "${SIM_VEHICLE:-}" ]]; then
    (cd "$dir" && "$SIM_VEHICLE" -v ArduCopter -I "$i" --sysid "$sysid" --no-mavproxy \
      --custom-location="$HOME_LAT,$lon,$HOME_ALT,0" --speedup "$SPEEDUP" \
      -A "--serial0 udpclient:127.0.0.1:$port" > "$dir/sitl.log" 2>&1) &
  else
    defaults="$parm"
    if [[ -n "${ARDUPILOT_HOME:-}" && -f "$ARDUPILOT_HOME/Tools/autotest/default_params/copter.parm" ]]; then
      defaults="$ARDUPILOT_HOME/Tools/autotest/default_params/copter.parm,$parm"
    fi
    (cd "$dir" && "$BIN" --model + --speedup "$SPEEDUP" -I "$i" --defaults "$defaults" \
      --home "$HOME_LAT,$lon,$HOME_ALT,0" --serial0 "udpclient:127.0.0.1:$port" > "$dir/sitl.log" 2>&1) &
  fi
  pids+=("$!")
  echo "instance $i: sysid $sysid, home $HOME_LAT,$lon, sends to udp 127.0.0.1:$port (commander: udpin:127.0.0.1:$port)"
done
echo "started $N ArduCopter SITL instances; Ctrl-C stops them"
wait
