#!/usr/bin/env bash
# The sweep of bad input and faults of docs/faults.md ("Classes of abuse"), run as a user would.
#
# Usage: scripts/abuse.sh [--keep] [PATTERN]
#   PATTERN   run only the cases whose name contains it
#   --keep    keep the scratch directory (default: removed at the end)
# Prints one line per case, "held" or "NOT HELD: <what was seen>", and a summary line; exits 0
# only when every case held. Every case in under 10 minutes on a 2-core machine (most of it
# the SIL start-ups of the isolation and crash cases).
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
KEEP=0 PATTERN=""
while [ $# -gt 0 ]; do
  case "$1" in
    --keep) KEEP=1; shift ;;
    -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) PATTERN="$1"; shift ;;
  esac
done
set +u
# shellcheck disable=SC1091
. "$ROOT/scripts/env.sh" || exit 2
set -u
SIL="$ROOT/scripts/sil.sh"
W="$(mktemp -d /tmp/balloon-abuse.XXXXXX)"
BG=()
cleanup() {
  local p
  for p in "${BG[@]}"; do kill -INT -- "-$p" 2>/dev/null; done
  for p in "${BG[@]}"; do timeout 30 tail --pid="$p" -f /dev/null 2>/dev/null; kill -KILL -- "-$p" 2>/dev/null; done
  mountpoint -q "$W/full" 2>/dev/null && umount "$W/full"
  [ "$KEEP" = 1 ] && echo "abuse.sh: scratch kept in $W" || rm -rf "$W"
}
trap cleanup EXIT
HELD=0 FAILED=0
report() {  # name ok detail
  if [ "$2" = 1 ]; then printf 'held      %s\n' "$1"; HELD=$((HELD + 1))
  else printf 'NOT HELD  %s: %s\n' "$1" "$3"; FAILED=$((FAILED + 1)); fi
}
want() { [ -z "$PATTERN" ] || [[ "$1" == *"$PATTERN"* ]]; }
node() { find "$ROOT/install" -path "*/$1" -type f | head -n 1; }
run_pids() { pgrep -f -- "$1" | grep -vx "$$" || true; }  # live processes naming a run dir
bg() { setsid "$@" & BG+=($!); disown "$!"; }  # a run of its own session, stopped at exit
wait_line() {  # file pattern timeout_s
  local t0=$SECONDS
  until grep -q -- "$2" "$1" 2>/dev/null; do [ $((SECONDS - t0)) -lt "$3" ] || return 1; sleep 0.2; done
}
one_line_code() {  # name expected_rc needle command... : rc, one line on stderr naming it
  local name="$1" want_rc="$2" needle="$3"; shift 3
  want "$name" || return 0
  local err rc
  err="$("$@" 2>&1 >/dev/null)"; rc=$?
  if [ "$rc" = "$want_rc" ] && [[ "$err" == *"$needle"* ]] && [[ "$err" != *Traceback* ]]; then
    report "$name" 1
  else report "$name" 0 "rc $rc, stderr: $(tail -n 1 <<< "$err" | cut -c1-160)"; fi
}
free_domain() {  # the domain an automatic run would take now
  local d
  for d in $(seq "${1:-20}" "${2:-120}"); do
    if ( exec 8>"/tmp/balloon-ros-domain-$d.lock"; flock -n 8 ); then echo "$d"; return; fi
  done
}

# --- bad input: parameters, one validation path for files and -p -------------------------
balloon sil-config --scenario nominal --seed 3 --duration 5 --out "$W/p" > /dev/null
export ROS_DOMAIN_ID="$(free_domain 150 230)" ROS_LOG_DIR="$W/ros"
one_line_code "p-beside-params-file-arbiter-armed" 2 "arbiter.armed = 0: must be true or false" \
  timeout 60 "$(node arbiter_node)" --ros-args --params-file "$W/p/arbiter.yaml" -p arbiter.armed:=0
one_line_code "p-beside-params-file-plant-m_C" 2 "m_C = 'abc'" \
  timeout 60 "$(node plant_node)" --ros-args --params-file "$W/p/plant.yaml" -p m_C:=abc
one_line_code "p-beside-params-file-controller" 2 "controller.accel_max = 'abc'" \
  timeout 90 "$(node controller_node)" --ros-args --params-file "$W/p/controller.yaml" -p controller.accel_max:=abc
one_line_code "plant-damper-maybe" 2 "'damper' to 'maybe'" \
  timeout 60 "$(node plant_node)" --ros-args -p damper:=maybe
one_line_code "recorder-unknown-parameter" 2 "unknown parameter(s) ['bogus']" \
  timeout 60 "$(node recorder_node)" --ros-args --params-file "$W/p/recorder.yaml" -p bogus:=1
if chrt -f 10 true 2>/dev/null; then
  one_line_code "realtime-start-with-blas-free" 2 "BLAS thread pools free" \
    timeout 60 chrt -f 10 "$(node arbiter_node)"
fi
unset ROS_DOMAIN_ID

# --- bad input: scenarios and the command line --------------------------------------------
printf 'plant: {wind_scale: [0.1\n' > "$W/syntax.yaml"
: > "$W/empty.yaml"
echo "just a string" > "$W/bare.yaml"
printf 'plant: {no_such: 1}\n' > "$W/plant-key.yaml"
printf 'sensors: {imu.no_such: 1}\n' > "$W/sensors-key.yaml"
printf 'initial: {theta_P_deg: 400}\n' > "$W/theta400.yaml"
printf 'initial: {theta_P_deg: .nan}\n' > "$W/nan.yaml"
sim() { balloon simulate --duration 1 --seed 1 --out "$W/sim-$1" "${@:2}"; }
one_line_code "scenario-yaml-syntax-simulate" 2 "not valid YAML at line 2" sim a --scenario "$W/syntax.yaml"
one_line_code "scenario-yaml-syntax-sil" 2 "not valid YAML at line 2" "$SIL" --scenario "$W/syntax.yaml" --out "$W/sil-syntax"
one_line_code "scenario-empty" 2 "the file is empty" sim b --scenario "$W/empty.yaml"
one_line_code "scenario-bare-string" 2 "expected a mapping of scenario keys" sim c --scenario "$W/bare.yaml"
one_line_code "scenario-unknown-plant-key" 2 "unknown plant parameter 'no_such'" sim d --scenario "$W/plant-key.yaml"
one_line_code "scenario-unknown-sensors-key" 2 "unknown imu field(s) ['no_such']" sim e --scenario "$W/sensors-key.yaml"
one_line_code "initial-theta-400" 2 "initial.theta_P_deg = 400 out of range" sim f --scenario "$W/theta400.yaml"
one_line_code "initial-nan-sil-config" 2 "must be a finite number" \
  balloon sil-config --scenario "$W/nan.yaml" --seed 1 --out "$W/cfg-nan"
one_line_code "duration-0-sil" 2 "--duration must be a positive number" "$SIL" --duration 0 --out "$W/sil-d0"
one_line_code "duration-0-simulate" 2 "--duration must be a positive number" \
  balloon simulate --duration 0 --seed 1 --out "$W/sim-d0"
one_line_code "seed-negative-simulate" 2 "--seed must be a non-negative integer" \
  balloon simulate --duration 1 --seed -1 --out "$W/sim-s"
one_line_code "simulate-out-unwritable" 2 "cannot write there" \
  balloon simulate --duration 1 --seed 1 --out /proc/balloon-abuse/out
one_line_code "sil-out-unwritable" 2 "cannot write there" "$SIL" --duration 1 --out /proc/balloon-abuse/out

if want "relative-paths-are-the-callers"; then
  mkdir -p "$W/cwd" && cp "$W/theta400.yaml" "$W/cwd/s.yaml" && sed -i 's/400/3/' "$W/cwd/s.yaml"
  ( cd "$W/cwd" && "$SIL" --scenario s.yaml --duration 1 --seed 3 --rt-priority 0 --no-analysis --out rel > "$W/rel.log" 2>&1 )
  ok=0; [ -d "$W/cwd/rel/bag" ] && [ ! -e "$ROOT/rel" ] && ok=1
  report "relative-paths-are-the-callers" "$ok" "no $W/cwd/rel/bag ($(tail -n 1 "$W/rel.log"))"
fi

if want "no-analysis-leaves-no-stale-metrics"; then
  mkdir -p "$W/stale" && echo '{"release_time_s": 1}' > "$W/stale/metrics.json"
  "$SIL" --duration 1 --seed 3 --rt-priority 0 --no-analysis --out "$W/stale" > "$W/stale.log" 2>&1
  ok=0; [ -d "$W/stale/bag" ] && [ ! -e "$W/stale/metrics.json" ] && ok=1
  report "no-analysis-leaves-no-stale-metrics" "$ok" "metrics.json beside the new bag"
fi

# --- isolation -------------------------------------------------------------------------------
if want "explicit-domain-is-locked"; then
  d="$(free_domain)"
  bg "$SIL" --duration 60 --seed 3 --rt-priority 0 --no-analysis --domain-id "$d" --out "$W/dom-a" > "$W/dom-a.log" 2>&1
  wait_line "$W/dom-a.log" "ROS_DOMAIN_ID=$d" 60
  err="$("$SIL" --duration 60 --domain-id "$d" --out "$W/dom-b" 2>&1 >/dev/null)"; rc=$?
  ok=0; [ "$rc" = 2 ] && [[ "$err" == *"ROS domain $d is in use"* ]] && [ ! -e "$W/dom-b" ] && ok=1
  report "explicit-domain-is-locked" "$ok" "second --domain-id $d: rc $rc, $err"
  if want "automatic-domain-avoids-an-explicit-one"; then
    bg "$SIL" --duration 60 --seed 3 --rt-priority 0 --no-analysis --out "$W/dom-c" > "$W/dom-c.log" 2>&1
    wait_line "$W/dom-c.log" "ROS_DOMAIN_ID=" 60
    ok=0; grep -q "ROS_DOMAIN_ID=$d," "$W/dom-c.log" || ok=1
    report "automatic-domain-avoids-an-explicit-one" "$ok" "$(head -n 1 "$W/dom-c.log")"
  fi
  for p in "${BG[@]}"; do kill -INT -- "-$p" 2>/dev/null; done
fi

if want "foreign-publisher-stops-the-run"; then
  d="$(free_domain 150 230)"
  bg "$SIL" --duration 300 --seed 3 --domain-id "$d" --out "$W/foreign" > "$W/foreign.log" 2>&1
  pid=$!
  if wait_line "$W/foreign.log" flying 120; then
    ROS_DOMAIN_ID="$d" ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST timeout 60 python -c "
import time, rclpy
from balloon_msgs.msg import ActuatorCommand
rclpy.init(); n = rclpy.create_node('rogue')
p = n.create_publisher(ActuatorCommand, '/actuator/command', 10)
while True: p.publish(ActuatorCommand()); time.sleep(0.1)" > /dev/null 2>&1 &
    rogue=$!
    timeout 60 tail --pid="$pid" -f /dev/null; kill "$rogue" 2>/dev/null
  fi
  ok=0
  grep -q "FOREIGN PUBLISHER.*/actuator/command has 2 publishers.*/rogue" "$W/foreign.log" \
    && [ ! -e "$W/foreign/metrics.json" ] && ! grep -qh "RELEASE at" "$W"/foreign/logs/*.log && ok=1
  report "foreign-publisher-stops-the-run" "$ok" "$(tail -n 2 "$W/foreign.log" | tr '\n' ' ')"
fi

if want "two-default-runs-at-once"; then
  "$SIL" --duration 10 --seed 3 --no-analysis --out "$W/two-x" > "$W/two-x.log" 2>&1 &
  x=$!
  "$SIL" --duration 10 --seed 3 --no-analysis --out "$W/two-y" > "$W/two-y.log" 2>&1; ry=$?
  wait "$x"; rx=$?
  same="$(python - "$W/two-x/bag" "$W/two-y/bag" <<'PY' 2>&1
import sys
import numpy as np
from balloon_tools.bag import read_bag
a, b = (read_bag(p) for p in sys.argv[1:])
topics = ("/actuator/command", "/plant/state", "/estimator/state", "/drop/status")
def same(x, y):
    x, y = np.asarray(x), np.asarray(y)
    return x.shape == y.shape and (np.array_equal(x, y, equal_nan=True) if x.dtype.kind in "fc"
                                   else np.array_equal(x, y))
diff = [t for t in topics
        if a[t].fields.keys() != b[t].fields.keys()
        or not all(same(a[t].fields[c], b[t].fields[c]) for c in a[t].fields)]
print("same" if not diff else f"differ on {diff}")
PY
)"
  ok=0; [ "$rx" = 0 ] && [ "$ry" = 0 ] && [ "$same" = same ] && ok=1
  report "two-default-runs-at-once" "$ok" "exit codes $rx / $ry, bags: $same"
fi

# --- crash safety ----------------------------------------------------------------------------
for sig in KILL HUP QUIT; do
  name="sig$sig-of-sil-sh-no-orphans-bag-readable"
  want "$name" || continue
  run="$W/crash-$sig"
  bg "$SIL" --duration 120 --seed 3 --no-analysis --out "$run" > "$run.log" 2>&1
  pid=$!
  wait_line "$run.log" flying 120 && sleep 3
  kill "-$sig" "$pid"
  timeout 60 tail --pid="$pid" -f /dev/null
  t0=$(date +%s.%N)
  while [ -n "$(run_pids "$run/")" ] && [ "$(echo "$(date +%s.%N) - $t0 < 2" | bc)" = 1 ]; do sleep 0.05; done
  left="$(run_pids "$run/" | tr '\n' ' ')"
  repair="$(balloon repair "$run/bag" 2>&1)"
  ok=0; [ -z "$left" ] && [[ "$repair" == *"nothing to repair"* ]] && grep -q "closed " "$run/logs/recorder.log" && ok=1
  report "$name" "$ok" "left after 2 s: [${left}], repair: $repair"
done

# --- resources -------------------------------------------------------------------------------
if want "full-disk-stops-the-run"; then
  mkdir -p "$W/full"
  if mount -t tmpfs -o size=3m tmpfs "$W/full" 2>/dev/null; then
    err="$("$SIL" --duration 120 --seed 3 --out "$W/full/run" 2>&1 >/dev/null)"; rc=$?
    ok=0; [ "$rc" = 1 ] && [[ "$err" == *"No space left on device"* ]] && [ ! -e "$W/full/run/metrics.json" ] && ok=1
    report "full-disk-stops-the-run" "$ok" "rc $rc: $(tail -n 1 <<< "$err")"
    umount "$W/full"
  else
    printf 'skipped   full-disk-stops-the-run (cannot mount a small tmpfs here)\n'
  fi
fi

echo "abuse.sh: $HELD held, $FAILED not held"
[ "$FAILED" = 0 ]
