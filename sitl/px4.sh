#!/usr/bin/env bash
# Start N PX4 SITL instances for `swarmcore run --config
# configs/sitl/px4-4.toml` (not run by CI; needs a PX4-Autopilot build).
#
# Instance i (0-based): sysid i+1, its offboard/API MAVLink link on UDP
# 14540+i (PX4's multi-instance convention; the commander listens there,
# udpin), the GCS link on 14550. Default simulator: SIH (no Gazebo needed),
# homes 9 m apart east of PX4's default home, so every vehicle has its own
# EKF origin.
#
#   sitl/px4.sh [N=4]
#
# Environment:
#   PX4_HOME_DIR  the PX4-Autopilot checkout (default ~/PX4-Autopilot), built
#                 with `make px4_sitl` (SIH) or `make px4_sitl gz_x500`
#   PX4_MODEL     `sih` (default) or a Gazebo model such as `gz_x500`
#   WORKDIR       per-instance working folders (default /tmp/swarmcore-px4)
#
# Recommended for a commander crash (docs/PROTOCOL.md): COM_OBL_RC_ACT and
# NAV_DLL_ACT (data-link loss action, e.g. 2 = hold / 3 = RTL).
set -euo pipefail
N="${1:-4}"
PX4_HOME_DIR="${PX4_HOME_DIR:-$HOME/PX4-Autopilot}"
PX4_MODEL="${PX4_MODEL:-sih}"
WORKDIR="${WORKDIR:-/tmp/swarmcore-px4}"
BIN="$PX4_HOME_DIR/build/px4_sitl_default/bin/px4"
ETC="$PX4_HOME_DIR/build/px4_sitl_default/etc"
if [[ ! -x "$BIN" ]]; then
  echo "PX4 SITL not found at $BIN: build it (make px4_sitl) or set PX4_HOME_DIR" >&2
  exit 1
fi
HOME_LAT=47.397742
HOME_LON=8.545594
HOME_ALT=488
# 9 m east at this latitude, in degrees of longitude.
DLON=0.0001195

pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap cleanup EXIT INT TERM

for ((i = 0; i < N; i++)); do
  dir="$WORKDIR/$i"
  mkdir -p "$dir"
  lon=$(awk -v a="$HOME_LON" -v d="$DLON" -v i="$i" 'BEGIN { printf "%.7f", a + d * i }')
  if [[ "$PX4_MODEL" == "sih" ]]; then
    export PX4_SYS_AUTOSTART=10040 PX4_SIMULATOR=sihsim
  else
    export PX4_SYS_AUTOSTART=4001 PX4_SIM_MODEL="$PX4_MODEL" PX4_GZ_MODEL_POSE="0,$((i * 9))"
    [[ "$i" -gt 0 ]] && export PX4_GZ_STANDALONE=1
  fi
  (cd "$dir" && PX4_HOME_LAT="$HOME_LAT" PX4_HOME_LON="$lon" PX4_HOME_ALT="$HOME_ALT" \
    "$BIN" -i "$i" -d "$ETC" > "$dir/px4.log" 2>&1) &
  pids+=("$!")
  echo "instance $i: sysid $((i + 1)), home $HOME_LAT,$lon, offboard link udp 14540+$i (commander: udpin:127.0.0.1:$((14540 + i)))"
done
echo "started $N PX4 SITL instances; Ctrl-C stops them"
wait
