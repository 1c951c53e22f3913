#!/usr/bin/env bash
# Start N real PX4 SITL instances with the SIH simulator (no Gazebo) for
# `swarmcore run --config configs/sitl/px4-4.toml` (not run by CI; needs a
# PX4-Autopilot build with `make px4_sitl`).
#
#   sitl/px4.sh [N=4] [--first I] [--port P] [--gcs-port G]
#               [--home LAT,LON,ALT] [--spacing M] [--log] [--workdir DIR]
#
# The k-th instance started (k = 0..N-1) is PX4 instance i = I+k (-i i):
#   sysid i+1 (PX4's own rule), the SIH home M metres east of the previous
#   one (default 9 m east of PX4's Zurich home per instance, so each vehicle
#   has its own EKF origin), its offboard/API MAVLink link binding UDP
#   14580+i and sending to 127.0.0.1:P+k (default P = 14540: the commander
#   listens there, udpin), its GCS link binding 18570+i and sending to
#   G+k (default: 14550 for every instance, PX4's stock behaviour).
# Two fleets side by side need distinct instance numbers (--first: PX4 keeps
# lock files /tmp/px4_lock-i and /tmp/px4-sock-i) and distinct ports, e.g.
# `sitl/px4.sh 4 --first 10 --port 14640 --gcs-port 14660`.
#
# How: each instance runs in its own writable folder DIR/<i> (default
# /tmp/swarmcore-px4/<i>), first on PATH (then DIR/bin, the module links),
# holding its own `px4-rc.params`
# (SIH home, no .ulg logging unless --log) and `px4-rc.mavlink` (the two links
# above), which PX4's rcS sources from PATH. PX4_HOME_LAT/LON are not used:
# v1.15's px4-rc.simulator copies them as they are into SIH_LOC_LAT0/LON0,
# integers in degrees x 1e7, so degrees put every vehicle near 0 N 0 E. The
# home's unit is read from the build's parameter metadata
# (etc/extras/parameters.json.xz; else from the version in the binary): an
# Int32 in deg*1e7 or a Float in deg; any other version is refused, named.
#
# The pids are written to DIR/pids ("instance pid" per line). The recorded
# pid is the px4 process itself (exec), started under `setpriv --pdeathsig
# KILL`: a PX4 process does not die with its parent otherwise. On exit,
# Ctrl-C or SIGTERM the script kills every recorded pid and waits for them.
#
# Environment:
#   PX4_HOME_DIR  the PX4-Autopilot tree: $PX4_HOME_DIR/build/px4_sitl_default/{bin/px4,etc}
#
# PX4 refuses to arm for about 33-38 s after boot; the commander retries.
# The failsafes are set for a commander crash (docs/PROTOCOL.md):
# COM_OBL_RC_ACT=5 (offboard loss: Hold, COM_OF_LOSS_T = 1 s after the last
# setpoint) and NAV_DLL_ACT=2 (data-link loss: Return, COM_DL_LOSS_T = 10 s
# after the last GCS heartbeat).
set -euo pipefail

usage() { sed -n '2,19p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }

N=4
FIRST=0
PORT=14540
GCS_PORT=""
HOME_LAT=47.397742
HOME_LON=8.545594
HOME_ALT=488
SPACING=9
LOG=0
WORKDIR="${WORKDIR:-/tmp/swarmcore-px4}"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --first) FIRST="$2"; shift 2 ;;
    --port) PORT="$2"; shift 2 ;;
    --gcs-port) GCS_PORT="$2"; shift 2 ;;
    --home) IFS=, read -r HOME_LAT HOME_LON HOME_ALT <<< "$2"; shift 2 ;;
    --spacing) SPACING="$2"; shift 2 ;;
    --log) LOG=1; shift ;;
    --workdir) WORKDIR="$2"; shift 2 ;;
    -h|--help) usage ;;
    [0-9]*) N="$1"; shift ;;
    *) echo "unknown argument: $1" >&2; usage ;;
  esac
done
for v in N FIRST PORT; do
  [[ "${!v}" =~ ^[0-9]+$ ]] || { echo "$v must be a whole number, got '${!v}'" >&2; exit 2; }
done
[[ -z "$GCS_PORT" || "$GCS_PORT" =~ ^[0-9]+$ ]] || { echo "--gcs-port must be a whole number" >&2; exit 2; }
if ((N < 1 || FIRST + N > 254 || PORT + N > 65536)); then
  echo "bad fleet: $N instances from $FIRST on ports $PORT.." >&2
  exit 2
fi

if [[ -z "${PX4_HOME_DIR:-}" ]]; then
  echo "PX4_HOME_DIR is not set: point it at a PX4-Autopilot tree built with 'make px4_sitl'" >&2
  exit 1
fi
BUILD="$PX4_HOME_DIR/build/px4_sitl_default"
BIN="$BUILD/bin/px4"
ETC="$BUILD/etc"
if [[ ! -x "$BIN" || ! -f "$ETC/init.d-posix/rcS" ]]; then
  echo "PX4 SITL not found at $BIN (with $ETC/init.d-posix/rcS): build it (make px4_sitl) or fix PX4_HOME_DIR" >&2
  exit 1
fi

# The version the build names itself (for messages, and when there is no
# metadata): the firmware path in the component metadata, else the binary's
# own tag (as `strings` shows it, e.g. v1.15.2-dirty).
VERSION=""
if [[ -f "$ETC/extras/component_general.json.xz" ]] && command -v xz >/dev/null 2>&1; then
  VERSION="$(xz -dc "$ETC/extras/component_general.json.xz" | grep -o 'Firmware/v[^/]*' | head -n 1 | sed 's,Firmware/,,' || true)"
fi
if [[ -z "$VERSION" ]]; then
  VERSION="$(grep -a -o -E 'v1\.[0-9]{1,2}\.[0-9]{1,2}-(dirty|base|[0-9]+-g[0-9a-f]+)' "$BIN" | head -n 1 || true)"
fi
VERSION="${VERSION:-unknown version}"

# How SIH_LOC_LAT0/LON0 are written in this build: "e7" or "deg".
home_unit() {
  local meta="$ETC/extras/parameters.json.xz" obj type units
  if [[ -f "$meta" ]] && command -v xz >/dev/null 2>&1; then
    obj="$(xz -dc "$meta" | grep -o '{[^{}]*"name": *"SIH_LOC_LAT0"[^{}]*}' || true)"
    if [[ -z "$obj" ]]; then
      echo "PX4 $VERSION has no parameter SIH_LOC_LAT0 in $meta: this launcher cannot set its SIH home" >&2
      return 1
    fi
    type="$(grep -o '"type": *"[^"]*"' <<< "$obj" | sed 's/.*"\([^"]*\)"$/\1/')"
    units="$(grep -o '"units": *"[^"]*"' <<< "$obj" | sed 's/.*"\([^"]*\)"$/\1/' || true)"
    case "$type/$units" in
      'Int32/deg*1e7') echo e7 ;;
      Float/deg) echo deg ;;
      *)
        echo "PX4 $VERSION: SIH_LOC_LAT0 is $type in '${units:-no unit}', which this launcher cannot handle" >&2
        return 1
        ;;
    esac
  else
    # No metadata to read: only the versions known to take deg x 1e7.
    case "$VERSION" in
      v1.13.* | v1.14.* | v1.15.*) echo e7 ;;
      *)
        echo "PX4 $VERSION without $meta (or without xz): cannot tell the unit of SIH_LOC_LAT0; refusing" >&2
        return 1
        ;;
    esac
  fi
}
UNIT="$(home_unit)" || exit 1

# shellcheck source=sitl/fleet-lib.sh
source "$(dirname "${BASH_SOURCE[0]}")/fleet-lib.sh"

mkdir -p "$WORKDIR"
# rcS runs PX4's commands as px4-<module> found on PATH, each a symlink to
# the px4 binary (it dispatches on its name). A copied build can hold them
# as plain files, which the shell cannot run ("px4-param: Permission
# denied"): our own links, first on PATH, do not depend on that.
MODBIN="$WORKDIR/bin"
mkdir -p "$MODBIN"
for f in "$BUILD"/bin/px4-*; do
  name="$(basename "$f")"
  if [[ "$name" == *.sh ]]; then
    ln -sfn "$f" "$MODBIN/$name"
  else
    ln -sfn "$BIN" "$MODBIN/$name"
  fi
done
fleet_begin "$WORKDIR" "PX4 SITL"

# The simulator's home comes from the parameters below, never from these.
unset PX4_HOME_LAT PX4_HOME_LON PX4_HOME_ALT

for ((k = 0; k < N; k++)); do
  i=$((FIRST + k))
  dir="$WORKDIR/$i"
  mkdir -p "$dir"
  lon=$(east_lon "$HOME_LAT" "$HOME_LON" "$SPACING" "$k")
  if [[ "$UNIT" == e7 ]]; then
    lat_p=$(awk -v d="$HOME_LAT" 'BEGIN { printf "%.0f", d * 1e7 }')
    lon_p=$(awk -v d="$lon" 'BEGIN { printf "%.0f", d * 1e7 }')
  else
    lat_p="$HOME_LAT"
    lon_p="$lon"
  fi
  port=$((PORT + k))
  gcs_remote=""
  gcs_note="14550"
  if [[ -n "$GCS_PORT" ]]; then
    gcs_remote="-o $((GCS_PORT + k))"
    gcs_note="$((GCS_PORT + k))"
  fi
  {
    echo "# written by sitl/px4.sh: instance $i"
    echo "param set SIH_LOC_LAT0 $lat_p"
    echo "param set SIH_LOC_LON0 $lon_p"
    echo "param set SIH_LOC_H0 $HOME_ALT"
    ((LOG)) || echo "param set SDLOG_MODE -1"
    # If the commander dies: Hold 1 s after its last setpoint, Return 10 s
    # after its last heartbeat.
    echo "param set COM_OBL_RC_ACT 5"
    echo "param set NAV_DLL_ACT 2"
  } > "$dir/px4-rc.params"
  # The stock file's GCS and offboard links, with our remote ports; the
  # payload, gimbal and SIH-display links are left out (nothing listens).
  cat > "$dir/px4-rc.mavlink" << EOF
# written by sitl/px4.sh: instance $i
mavlink start -x -u $((18570 + i)) -r 4000000 -f $gcs_remote
mavlink stream -r 50 -s POSITION_TARGET_LOCAL_NED -u $((18570 + i))
mavlink stream -r 50 -s LOCAL_POSITION_NED -u $((18570 + i))
mavlink stream -r 50 -s GLOBAL_POSITION_INT -u $((18570 + i))
mavlink stream -r 50 -s ATTITUDE -u $((18570 + i))
mavlink stream -r 50 -s ATTITUDE_QUATERNION -u $((18570 + i))
mavlink stream -r 50 -s ATTITUDE_TARGET -u $((18570 + i))
mavlink stream -r 50 -s SERVO_OUTPUT_RAW_0 -u $((18570 + i))
mavlink stream -r 20 -s RC_CHANNELS -u $((18570 + i))
mavlink start -x -u $((14580 + i)) -r 4000000 -f -m onboard -o $port
EOF
  # exec: the pid recorded is px4 itself, not a subshell.
  (cd "$dir" && PATH="$dir:$MODBIN:$PATH" PX4_SYS_AUTOSTART=10040 PX4_SIMULATOR=sihsim \
    exec "${PDEATH[@]}" "$BIN" -i "$i" -d "$ETC" > "$dir/px4.log" 2>&1) &
  fleet_record "$i" "$!"
  echo "instance $i (pid $!): sysid $((i + 1)), SIH home $HOME_LAT,$lon,$HOME_ALT, offboard link -> udp 127.0.0.1:$port (commander: udpin:127.0.0.1:$port), GCS link -> udp $gcs_note, folder $dir"
done
echo "started $N PX4 SITL instances ($VERSION, SIH home in ${UNIT/e7/deg x 1e7}; pids in $PIDFILE); Ctrl-C stops them"
fleet_wait
