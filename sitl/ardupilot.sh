#!/usr/bin/env bash
# Start N real ArduCopter SITL instances for `swarmcore run --config
# configs/sitl/ardupilot-3.toml` (not run by CI; needs an ArduPilot build).
#
#   sitl/ardupilot.sh [N=3] [--first I] [--port P] [--home LAT,LON,ALT]
#                     [--spacing M] [--speedup X] [--workdir DIR]
#
# The k-th instance started (k = 0..N-1) is SITL instance i = I+k (-I i):
#   sysid i+1 (MAV_SYSID in 4.7, SYSID_THISMAV before; both are written),
#   home M metres east of the previous one (default 9 m east of CMAC per
#   instance, so each vehicle has its own EKF origin), SERIAL0 a UDP client
#   to 127.0.0.1:P+k (default P = 14550: the commander listens there, udpin),
#   SERIAL1 a spare MAVLink TCP server on 5762+10*i (SITL's own numbering).
# Two fleets side by side need distinct instance numbers (--first) and
# distinct ports (--port), e.g. `sitl/ardupilot.sh 3 --first 10 --port 14650`.
#
# Each instance runs in its own writable folder DIR/<i> (default
# /tmp/swarmcore-ap/<i>: eeprom, logs, sitl.log); the pids are written to
# DIR/pids ("instance pid" per line). The recorded pid is the arducopter
# process itself (exec), started under `setpriv --pdeathsig KILL` so it dies
# with this script even on SIGKILL; on exit, Ctrl-C or SIGTERM the script
# kills every recorded pid and waits for them.
#
# Environment:
#   ARDUPILOT_HOME  the ArduPilot tree: $ARDUPILOT_HOME/build/sitl/bin/arducopter
#                   and $ARDUPILOT_HOME/Tools/autotest/default_params/copter.parm
#   ARDUCOPTER      the arducopter binary, if not under ARDUPILOT_HOME (else
#                   `arducopter` on PATH)
#
# Real ArduCopter SITL refuses to arm for about 40-45 s after boot; the
# commander retries. The GCS failsafe is set for a commander crash
# (docs/PROTOCOL.md): FS_GCS_ENABLE=1, RTL FS_GCS_TIMEOUT (5 s) after the
# last heartbeat from MAV_GCS_SYSID (255, the commander's sysid).
set -euo pipefail

usage() { sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }

N=3
FIRST=0
PORT=14550
HOME_LAT=-35.363261
HOME_LON=149.165230
HOME_ALT=584
SPACING=9
SPEEDUP=1
WORKDIR="${WORKDIR:-/tmp/swarmcore-ap}"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --first) FIRST="$2"; shift 2 ;;
    --port) PORT="$2"; shift 2 ;;
    --home) IFS=, read -r HOME_LAT HOME_LON HOME_ALT <<< "$2"; shift 2 ;;
    --spacing) SPACING="$2"; shift 2 ;;
    --speedup) SPEEDUP="$2"; shift 2 ;;
    --workdir) WORKDIR="$2"; shift 2 ;;
    -h|--help) usage ;;
    [0-9]*) N="$1"; shift ;;
    *) echo "unknown argument: $1" >&2; usage ;;
  esac
done
for v in N FIRST PORT; do
  [[ "${!v}" =~ ^[0-9]+$ ]] || { echo "$v must be a whole number, got '${!v}'" >&2; exit 2; }
done
if ((N < 1 || FIRST + N > 255 || PORT + N > 65536)); then
  echo "bad fleet: $N instances from $FIRST on ports $PORT.." >&2
  exit 2
fi

BIN="${ARDUCOPTER:-}"
if [[ -z "$BIN" ]]; then
  if [[ -n "${ARDUPILOT_HOME:-}" && -x "$ARDUPILOT_HOME/build/sitl/bin/arducopter" ]]; then
    BIN="$ARDUPILOT_HOME/build/sitl/bin/arducopter"
  elif command -v arducopter >/dev/null 2>&1; then
    BIN="$(command -v arducopter)"
  else
    echo "arducopter SITL not found: set ARDUPILOT_HOME (with build/sitl/bin/arducopter) or ARDUCOPTER" >&2
    exit 1
  fi
fi
COPTER_PARM=""
if [[ -n "${ARDUPILOT_HOME:-}" && -f "$ARDUPILOT_HOME/Tools/autotest/default_params/copter.parm" ]]; then
  COPTER_PARM="$ARDUPILOT_HOME/Tools/autotest/default_params/copter.parm"
else
  echo "warning: no \$ARDUPILOT_HOME/Tools/autotest/default_params/copter.parm; SITL's built-in defaults only" >&2
fi

# shellcheck source=sitl/fleet-lib.sh
source "$(dirname "${BASH_SOURCE[0]}")/fleet-lib.sh"

mkdir -p "$WORKDIR"
fleet_begin "$WORKDIR" "ArduCopter SITL"

for ((k = 0; k < N; k++)); do
  i=$((FIRST + k))
  dir="$WORKDIR/$i"
  mkdir -p "$dir"
  # Metres east to degrees of longitude at the home latitude.
  lon=$(east_lon "$HOME_LAT" "$HOME_LON" "$SPACING" "$k")
  port=$((PORT + k))
  sysid=$((i + 1))
  # The sysid is a parameter: give it through a defaults file per instance
  # (4.7 names it MAV_SYSID, earlier versions SYSID_THISMAV; the unknown one
  # is ignored).
  parm="$dir/swarmcore.parm"
  # FS_GCS_ENABLE 1: if the commander dies, the copter flies home (RTL)
  # on its own 5 s after its last heartbeat.
  printf 'SYSID_THISMAV %d\nMAV_SYSID %d\nFS_GCS_ENABLE 1\nFS_GCS_TIMEOUT 5\n' "$sysid" "$sysid" > "$parm"
  defaults="$parm"
  [[ -n "$COPTER_PARM" ]] && defaults="$COPTER_PARM,$parm"
  # exec: the pid recorded is arducopter itself, not a subshell.
  (cd "$dir" && exec "${PDEATH[@]}" "$BIN" --model + --speedup "$SPEEDUP" -I "$i" --defaults "$defaults" \
    --home "$HOME_LAT,$lon,$HOME_ALT,0" --serial0 "udpclient:127.0.0.1:$port" > "$dir/sitl.log" 2>&1) &
  fleet_record "$i" "$!"
  echo "instance $i (pid $!): sysid $sysid, home $HOME_LAT,$lon,$HOME_ALT, SERIAL0 -> udp 127.0.0.1:$port (commander: udpin:127.0.0.1:$port), SERIAL1 tcp 127.0.0.1:$((5762 + 10 * i)), folder $dir"
done
echo "started $N ArduCopter SITL instances (pids in $PIDFILE); Ctrl-C stops them"
fleet_wait
