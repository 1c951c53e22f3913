# Shared by sitl/ardupilot.sh and sitl/px4.sh (sourced, not run): starting
# autopilot processes whose recorded pids are the autopilots themselves,
# and stopping every one of them when the launcher stops or dies.

# PDEATH: the command prefix that kills a started process when this shell
# dies, even by SIGKILL (util-linux setpriv), or empty with a warning.
PDEATH=()
if command -v setpriv >/dev/null 2>&1 && setpriv --help 2>&1 | grep -q pdeathsig; then
  PDEATH=(setpriv --pdeathsig KILL)
else
  echo "warning: no setpriv --pdeathsig (util-linux): the instances survive a SIGKILL of this script" >&2
fi

# fleet_begin WORKDIR WHAT: the pid file WORKDIR/pids ("instance pid" per
# line) and a trap that stops every recorded pid on exit, Ctrl-C or
# SIGTERM (TERM, then KILL after 3 s). WHAT names the fleet in messages.
fleet_begin() {
  FLEET_WHAT="$2"
  PIDFILE="$1/pids"
  mkdir -p "$1"
  : > "$PIDFILE"
  pids=()
  trap fleet_cleanup EXIT INT TERM
}

fleet_cleanup() {
  trap - EXIT INT TERM
  ((${#pids[@]})) || exit 0
  kill -TERM "${pids[@]}" 2>/dev/null || true
  for _ in 1 2 3 4 5 6 7 8 9 10; do
    kill -0 "${pids[@]}" 2>/dev/null || break
    sleep 0.3
  done
  kill -KILL "${pids[@]}" 2>/dev/null || true
  wait 2>/dev/null || true
  echo "stopped ${#pids[@]} $FLEET_WHAT instances" >&2
  exit 0
}

# fleet_record INSTANCE PID: remember a started autopilot.
fleet_record() {
  pids+=("$2")
  echo "$1 $2" >> "$PIDFILE"
}

# east_lon LAT LON METRES K: the longitude K x METRES east of LON at LAT.
east_lon() {
  awk -v a="$2" -v lat="$1" -v m="$3" -v k="$4" \
    'BEGIN { printf "%.7f", a + k * m / (111319.49 * cos(lat * 3.14159265358979 / 180)) }'
}

# fleet_wait: until a signal, or until every instance has exited by itself.
fleet_wait() {
  local p rc alive
  while ((${#pids[@]})); do
    if wait -n "${pids[@]}" 2>/dev/null; then rc=0; else rc=$?; fi
    alive=()
    for p in "${pids[@]}"; do
      if kill -0 "$p" 2>/dev/null; then alive+=("$p"); else echo "pid $p exited (status $rc)" >&2; fi
    done
    pids=("${alive[@]}")
  done
}
