#!/usr/bin/env bash
# Software-in-the-loop run of the whole graph, without launch: every node is its own OS process
# (or, with --composed, the control chain of plant, sensors and controller is one).
#
# Usage: scripts/sil.sh [options]
#   --scenario NAME|FILE   scenario (default: nominal; see `balloon simulate --help`)
#   --duration S           sim seconds to fly, > 0 (default: the scenario's, else 300)
#   --seed N               master seed of every random generator (default 1)
#   --params FILE          plant parameter file (ROS 2 YAML) overriding the defaults
#   --damper|--no-damper   fit the ball damper or not (default: the scenario's)
#   --perfect-sensors      feed truth to the estimator (paper reproduction; marked everywhere)
#   --realtime             pace with the wall clock instead of lock-step (the default)
#   --separate-sensors     star tracker, encoder and IMU as three processes (default: one
#                          sensors node hosting the three models; the same measurements)
#   --composed             plant, sensors and controller nodes composed in ONE process
#                          (`chain_node`, one executor, intra-process delivery; in lock-step
#                          a tick's publications leave in one burst): the same topics,
#                          messages and results, faster; recorder and arbiter stay
#                          separate. logs/plant.log, sensors.log, controller.log -> chain.log
#   --stop-on-release      end the flight at the arbiter's release (lock-step: the plant then
#                          keeps within a tick of the arbiter, and stops a tick or two after it)
#   --rt-priority N        run plant, sensor and controller nodes SCHED_FIFO at priority N (1-99;
#                          needs CAP_SYS_NICE; 0 = the normal scheduler; each node raises itself
#                          once built, BLAS pinned to one thread): the control chain of a
#                          --realtime run then keeps its latency on a loaded machine, as on a
#                          flight computer. Default: lock-step 10 where permitted (else 0: the
#                          run says so), --realtime 0. Lock-step results do not depend on it, the
#                          speed does: under the normal scheduler every wake-up of another thread
#                          preempts the chain (10-70 times per tick measured, 2-core machine);
#                          the recorder and arbiter stay on the normal scheduler, and the plant
#                          never runs more than 0.25 s (recorder) / 2 s (arbiter) of sim time
#                          ahead of them (plant parameters recorder_max_lag, arbiter_max_lag)
#   --out DIR              run directory (default runs/<scenario>-s<seed>-<UTC time>)
#   --domain-id N          ROS_DOMAIN_ID (default: a free one in [20, 120]); either way held with
#                          a lock file for the run (refused when another run holds it). Traffic
#                          stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set)
#   --no-analysis          skip `balloon analyze` at the end
#   -h, --help             this text
# Writes DIR/ with bag/ (rosbag2, MCAP), logs/<node>.log (--composed: logs/chain.log, which the
# plant's, sensors' and controller's logs link to), params/ (everything the nodes read),
# metrics.json and report/report.html. Exits 0 only when every node ran and stopped cleanly and
# the analysis succeeded. Ctrl-C stops every child and still leaves a readable bag.
set -uo pipefail
# Started in the background by a non-interactive shell (`scripts/sil.sh ... &` in a script),
# bash inherits SIGINT ignored and cannot trap it, nor would the nodes see it: start again with
# the default disposition, so that SIGINT still stops the run cleanly (GNU env >= 8.31).
if [ -z "${SIL_SH_SIGNALS:-}" ] && [ -n "$(trap -p INT TERM)" ] && env --default-signal=INT true 2>/dev/null; then
  SIL_SH_SIGNALS=reset exec env --default-signal=INT,TERM bash "${BASH_SOURCE[0]}" "$@"
fi

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
usage() { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "${BASH_SOURCE[0]}"; }
die() { echo "sil.sh: $*" >&2; exit 2; }

SCENARIO=nominal DURATION="" SEED=1 PARAMS="" DAMPER="" PERFECT=0 REALTIME=0 OUT="" DOMAIN="" ANALYSIS=1 RTPRIO="" SEPARATE=0 STOPREL=0 COMPOSED=0
while [ $# -gt 0 ]; do
  case "$1" in
    --scenario) [ $# -ge 2 ] || die "--scenario needs a value"; SCENARIO="$2"; shift 2 ;;
    --duration) [ $# -ge 2 ] || die "--duration needs a value"; DURATION="$2"; shift 2 ;;
    --seed) [ $# -ge 2 ] || die "--seed needs a value"; SEED="$2"; shift 2 ;;
    --params) [ $# -ge 2 ] || die "--params needs a value"; PARAMS="$2"; shift 2 ;;
    --damper) DAMPER=1; shift ;;
    --no-damper) DAMPER=0; shift ;;
    --perfect-sensors) PERFECT=1; shift ;;
    --realtime) REALTIME=1; shift ;;
    --separate-sensors) SEPARATE=1; shift ;;
    --composed) COMPOSED=1; shift ;;
    --stop-on-release) STOPREL=1; shift ;;
    --rt-priority) [ $# -ge 2 ] || die "--rt-priority needs a value"; RTPRIO="$2"; shift 2 ;;
    --out) [ $# -ge 2 ] || die "--out needs a value"; OUT="$2"; shift 2 ;;
    --domain-id) [ $# -ge 2 ] || die "--domain-id needs a value"; DOMAIN="$2"; shift 2 ;;
    --no-analysis) ANALYSIS=0; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "sil.sh: unknown argument '$1'" >&2; usage >&2; exit 2 ;;
  esac
done
[[ "$SEED" =~ ^[0-9]+$ ]] || die "--seed must be a non-negative integer, got '$SEED'"
[ -z "$DURATION" ] || { [[ "$DURATION" =~ ^[0-9]+([.][0-9]+)?$ ]] && [[ "$DURATION" =~ [1-9] ]]; } || die "--duration must be a positive number of seconds, got '$DURATION'"
[ -z "$DOMAIN" ] || { [[ "$DOMAIN" =~ ^[0-9]+$ ]] && [ "$DOMAIN" -le 232 ]; } || die "--domain-id must be an integer in [0, 232], got '$DOMAIN'"
[ -z "$PARAMS" ] || [ -f "$PARAMS" ] || die "--params: no such file '$PARAMS'"
# relative paths are the caller's (the script works from the repository root)
abs() { case "$1" in /*) printf '%s' "$1" ;; *) printf '%s/%s' "$PWD" "$1" ;; esac; }
[ -z "$PARAMS" ] || PARAMS="$(abs "$PARAMS")"
[ -z "$OUT" ] || OUT="$(abs "$OUT")"
case "$SCENARIO" in */*|*.yaml|*.yml) SCENARIO="$(abs "$SCENARIO")" ;; esac
RTNOTE=""
if [ -n "$RTPRIO" ]; then
  { [[ "$RTPRIO" =~ ^[0-9]+$ ]] && [ "$RTPRIO" -le 99 ]; } || die "--rt-priority must be an integer in [0, 99], got '$RTPRIO'"
  if [ "$RTPRIO" = 0 ]; then RTPRIO=""
  else chrt -f "$RTPRIO" true 2>/dev/null || die "--rt-priority: SCHED_FIFO not permitted here (needs CAP_SYS_NICE)"
  fi
elif [ "$REALTIME" = 0 ]; then  # lock-step default: the chain SCHED_FIFO where permitted
  if chrt -f 10 true 2>/dev/null; then RTPRIO=10 RTNOTE="control chain SCHED_FIFO 10"
  else RTNOTE="control chain on the normal scheduler (SCHED_FIFO not permitted here)"
  fi
fi

cd "$ROOT"
# shellcheck disable=SC1091
set +u  # colcon's setup scripts read unset variables
. scripts/env.sh || die "the workspace is not set up: run scripts/setup.sh"
set -u
command -v balloon >/dev/null || die "'balloon' is not on PATH: run scripts/setup.sh (it builds the workspace)"

# --- a free ROS domain, held with a lock for the life of this script ---------------------------
# (an explicit --domain-id takes the same lock: two runs in one domain would record each other)
if [ -n "$DOMAIN" ]; then
  exec 9>"/tmp/balloon-ros-domain-$DOMAIN.lock" || die "cannot open /tmp/balloon-ros-domain-$DOMAIN.lock"
  flock -n 9 || die "--domain-id $DOMAIN: ROS domain $DOMAIN is in use by another run on this machine (lock /tmp/balloon-ros-domain-$DOMAIN.lock); choose another or leave it out"
else
  for d in $(seq 20 120); do
    exec 9>"/tmp/balloon-ros-domain-$d.lock"
    if flock -n 9; then DOMAIN=$d; break; fi
    exec 9>&-
  done
  [ -n "$DOMAIN" ] || die "no free ROS domain id in [20, 120] (too many runs on this machine?)"
fi
export ROS_DOMAIN_ID="$DOMAIN"
# SIL traffic stays on this host unless the caller says otherwise
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
scen_tag="$(basename "${SCENARIO%.yaml}")"
OUT="${OUT:-runs/${scen_tag}-s${SEED}-$(date -u +%Y%m%dT%H%M%SZ)}"
[ -e "$OUT/bag" ] && die "$OUT/bag already exists: refusing to overwrite a recorded flight (choose another --out)"
mkdir -p "$OUT/logs" "$OUT/params" 2>/dev/null && [ -w "$OUT/logs" ] && touch "$OUT/logs/.w" 2>/dev/null \
  || die "--out $OUT: cannot write there (read-only, no permission or no space)"
rm -f "$OUT/logs/.w"
OUT="$(cd "$OUT" && pwd)"
# results beside no bag are stale (an earlier run's): never left to pass for this run's
rm -rf "$OUT/metrics.json" "$OUT/report" "$OUT/status.txt" "$OUT/ledger"
# status.txt: why the run ended, for `balloon analyze` of a cut-short bag ("flying": this
# script was killed); written beside, then renamed
status() { printf '%s\n' "$*" > "$OUT/.status.part" 2>/dev/null && mv "$OUT/.status.part" "$OUT/status.txt"; }

export ROS_LOG_DIR="$OUT/logs/ros"
export PYTHONUNBUFFERED=1
export BALLOON_LEDGER_DIR="$OUT/ledger"  # what each node sent, for `balloon loss`

# --- per-node parameter files from the scenario -------------------------------------------------
cfg=(balloon sil-config --scenario "$SCENARIO" --seed "$SEED" --out "$OUT/params")
[ -n "$DURATION" ] && cfg+=(--duration "$DURATION")
[ -n "$PARAMS" ] && cfg+=(--params "$PARAMS")
[ "$DAMPER" = 1 ] && cfg+=(--damper)
[ "$DAMPER" = 0 ] && cfg+=(--no-damper)
[ "$PERFECT" = 1 ] && cfg+=(--perfect-sensors)
[ "$REALTIME" = 1 ] && cfg+=(--realtime)
[ "$SEPARATE" = 1 ] && cfg+=(--separate-sensors)
[ "$STOPREL" = 1 ] && cfg+=(--stop-on-release)
"${cfg[@]}" > "$OUT/logs/sil-config.log" 2>&1 || die "invalid configuration: $(grep -v '^[[:space:]]*$' "$OUT/logs/sil-config.log" | tail -n 1)"
read -r -a NODES < "$OUT/params/nodes.txt"   # start order, written by sil-config
if [ "$COMPOSED" = 1 ]; then
  [ "$SEPARATE" = 0 ] || die "--composed and --separate-sensors exclude each other"
  # the chain process stands for the plant (it owns the clock and ends the run)
  kept=(); for n in "${NODES[@]}"; do case "$n" in sensors|controller) ;; *) kept+=("$n") ;; esac; done
  NODES=("${kept[@]}")
fi

declare -A PID=()
exe_of() {  # node name -> executable
  case "$1" in
    plant) echo "$ROOT/install/balloon_plant/lib/balloon_plant/plant_node" ;;
    star_tracker) echo "$ROOT/install/balloon_sensors/lib/balloon_sensors/star_tracker_node" ;;
    encoder) echo "$ROOT/install/balloon_sensors/lib/balloon_sensors/encoder_node" ;;
    imu) echo "$ROOT/install/balloon_sensors/lib/balloon_sensors/imu_node" ;;
    sensors) echo "$ROOT/install/balloon_sensors/lib/balloon_sensors/sensors_node" ;;
    controller) echo "$ROOT/install/balloon_controller/lib/balloon_controller/controller_node" ;;
    arbiter) echo "$ROOT/install/balloon_controller/lib/balloon_controller/arbiter_node" ;;
    recorder) echo "$ROOT/install/balloon_tools/bin/recorder_node" ;;
    *) return 1 ;;
  esac
}

start_node() {
  local name="$1" exe
  exe="$(exe_of "$name")" || die "unknown node '$name' in nodes.txt"
  [ -x "$exe" ] || die "node executable $exe is missing: run scripts/setup.sh"
  local prio=()
  # real-time: the node raises itself to SCHED_FIFO once built (start-up work on the normal
  # scheduler), with its BLAS thread pools pinned to one thread (they spin-wait under FIFO)
  case "$name" in
    plant|sensors|star_tracker|encoder|imu|controller)
      [ -n "$RTPRIO" ] && prio=(env "BALLOON_RT_PRIORITY=$RTPRIO" OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1) ;;
  esac
  # own process group (setsid) so that a signal reaches the node and nothing else
  if [ "$name" = plant ] && [ "$COMPOSED" = 1 ]; then
    exe="$ROOT/install/balloon_tools/bin/chain_node"
    [ -x "$exe" ] || die "node executable $exe is missing: run scripts/setup.sh"
    local n; for n in plant sensors controller; do ln -sfn chain.log "$OUT/logs/$n.log"; done
    setsid "${prio[@]}" "$exe" --plant-params "$OUT/params/plant.yaml" \
      --sensors-params "$OUT/params/sensors.yaml" --controller-params "$OUT/params/controller.yaml" \
      > "$OUT/logs/chain.log" 2>&1 &
  else
    setsid "${prio[@]}" "$exe" --ros-args --params-file "$OUT/params/$name.yaml" -r __node:="$name" \
      > "$OUT/logs/$name.log" 2>&1 &
  fi
  PID[$name]=$!
}

wait_ready() {  # name timeout_s: wait for the READY line of a node, fail if it dies
  local name="$1" timeout="$2" t0=$SECONDS pat="READY"
  # the plant's own line (a composed chain's log also has the sensors' and controller's)
  [ "$name" = plant ] && pat="READY: \(lock-step\|real-time\) run"
  while ! grep -q "$pat" "$OUT/logs/$name.log" 2>/dev/null; do
    if ! kill -0 "${PID[$name]}" 2>/dev/null; then
      echo "sil.sh: node '$name' died during start-up; its log:" >&2
      tail -n 20 "$OUT/logs/$name.log" >&2
      return 1
    fi
    [ $((SECONDS - t0)) -lt "$timeout" ] || { echo "sil.sh: node '$name' not ready after ${timeout}s" >&2; return 1; }
    sleep 0.1
  done
}

stop_node() {  # name signal timeout_s -> exit code of the node (or 124 when it had to be killed)
  local name="$1" sig="$2" timeout="$3" pid="${PID[$1]:-}" t0=$SECONDS rc
  [ -n "$pid" ] || return 0
  if kill -0 "$pid" 2>/dev/null; then
    kill "-$sig" -- "-$pid" 2>/dev/null || kill "-$sig" "$pid" 2>/dev/null
    while kill -0 "$pid" 2>/dev/null; do
      if [ $((SECONDS - t0)) -ge "$timeout" ]; then
        echo "sil.sh: node '$name' ignored SIG$sig for ${timeout}s: killing it" >&2
        kill -KILL -- "-$pid" 2>/dev/null; wait "$pid" 2>/dev/null; unset "PID[$name]"; return 124
      fi
      sleep 0.05
    done
  fi
  wait "$pid" 2>/dev/null; rc=$?
  unset "PID[$name]"
  return "$rc"
}

STOPPING=0
stop_all() {  # plant first (no new data), then consumers, the recorder last (it drains)
  STOPPING=1
  local n
  for n in plant sensors star_tracker encoder imu controller arbiter; do stop_node "$n" INT 10 || true; done
  stop_node recorder INT 30 || true
}
on_signal() {  # SIGINT/SIGTERM (exit 130), SIGHUP (129: terminal closed), SIGQUIT (131)
  trap '' INT TERM HUP QUIT  # one stop, even when the terminal sends more
  echo "sil.sh: interrupted (SIG$1): stopping every node (the bag is closed properly)" >&2
  status "interrupted by SIG$1"
  stop_all
  echo "sil.sh: partial run left in $OUT" >&2
  case "$1" in HUP) exit 129 ;; QUIT) exit 131 ;; *) exit 130 ;; esac
}
for s in INT TERM HUP QUIT; do trap "on_signal $s" "$s"; done
trap '' PIPE  # a closed terminal or pipe: writes fail, the run still stops in order
on_exit() {  # what is still running at exit: SIGINT first (the recorder closes its bag), then KILL
  local p t0=$SECONDS
  rm -f "${OUT:-/nonexistent}/.metrics.json.part"
  for p in "${PID[@]}"; do kill -INT -- "-$p" 2>/dev/null; done
  for p in "${PID[@]}"; do
    while kill -0 "$p" 2>/dev/null && [ $((SECONDS - t0)) -lt 10 ]; do sleep 0.05; done
    kill -KILL -- "-$p" 2>/dev/null
  done
}
trap on_exit EXIT
# the nodes die with this script, even by SIGKILL (balloon_common.supervise)
export BALLOON_SUPERVISOR_PID=$$

status "flying: the run did not end (sil.sh killed?)"
echo "sil.sh: run directory $OUT (ROS_DOMAIN_ID=$ROS_DOMAIN_ID, scenario $SCENARIO, seed $SEED)"
[ -n "$RTNOTE" ] && echo "sil.sh: $RTNOTE"
t_start=$SECONDS
for n in "${NODES[@]}"; do
  [ "$n" = plant ] && continue
  start_node "$n"
done
for n in "${NODES[@]}"; do
  [ "$n" = plant ] && continue
  wait_ready "$n" 60 || { stop_all; exit 1; }
done
start_node plant
wait_ready plant 90 || { stop_all; exit 1; }
echo "sil.sh: all nodes up after $((SECONDS - t_start)) s; flying"

# --- fly: the plant ends the run; any other node dying first is a failure -----------------------
failed=""
while kill -0 "${PID[plant]}" 2>/dev/null; do
  for n in "${NODES[@]}"; do
    [ "$n" = plant ] && continue
    if ! kill -0 "${PID[$n]}" 2>/dev/null; then failed="$n"; break 2; fi
  done
  sleep 0.2
done
FOREIGN=0
foreign() {  # exit code 3 of a node: another flight's (or a tool's) publisher on its inputs
  [ "$FOREIGN" = 1 ] && return
  FOREIGN=1
  status "foreign publisher: not this run's messages alone"
  echo "sil.sh: FOREIGN PUBLISHER ($1): $(grep -ho 'error: /.* publishers where .*' "$OUT/logs/$1.log" | tail -n 1 | cut -c8-)" >&2
  echo "sil.sh: this run received messages that are not its own: no analysis, not a result" >&2
}
if [ -n "$failed" ]; then
  wait "${PID[$failed]}"; failed_rc=$?; unset "PID[$failed]"
  cause="$(grep -ho 'error: .*' "$OUT/logs/$failed.log" | tail -n 1 | cut -c8-)"
  status "node '$failed' exited during the run${cause:+: $cause}"
  if [ "$failed_rc" = 3 ]; then foreign "$failed"
  elif [ -n "$cause" ]; then echo "sil.sh: node '$failed' exited during the run: $cause" >&2
  else
    echo "sil.sh: node '$failed' exited during the run; its log:" >&2
    tail -n 20 "$OUT/logs/$failed.log" >&2
  fi
  stop_all
  exit 1
fi
wait "${PID[plant]}"; plant_rc=$?; unset "PID[plant]"
rc=0
if [ "$plant_rc" = 3 ]; then foreign plant; ANALYSIS=0 rc=1
elif [ "$plant_rc" != 0 ]; then echo "sil.sh: plant exited with $plant_rc; see $OUT/logs/plant.log" >&2; rc=1
fi
if [ "$plant_rc" = 0 ]; then status "complete"
else status "plant exited with $plant_rc: $(grep -ho 'error: .*' "$OUT/logs/plant.log" | tail -n 1 | cut -c8-)"
fi
for n in sensors star_tracker encoder imu controller arbiter; do
  # the flight is over and these nodes hold no data: one that does not stop on SIGINT is killed
  # (stop_node) and reported, but the run stands; the recorder must close its bag cleanly.
  stop_node "$n" INT 10 || echo "sil.sh: warning: node '$n' did not stop on SIGINT within 10 s (killed after the flight; see $OUT/logs/$n.log)" >&2
done
stop_node recorder INT 30; rec_rc=$?
if [ "$rec_rc" = 3 ]; then foreign recorder; ANALYSIS=0 rc=1
elif [ "$rec_rc" != 0 ]; then echo "sil.sh: recorder did not close the bag cleanly" >&2; rc=1
fi
echo "sil.sh: flight finished in $((SECONDS - t_start)) s wall: $(grep -ho 'DONE:.*' "$OUT/logs/plant.log" | tail -n 1)"
paced="$(grep -ho 'lock-step pacing: .*' "$OUT/logs/plant.log" | tail -n 1)"
[ -z "$paced" ] || echo "sil.sh: $paced"
# every message a node sent must be in the bag (balloon_tools.loss)
if [ -f "$OUT/bag/metadata.yaml" ]; then
  loss_rc=0
  senders=()  # the processes that leave a ledger (the recorder publishes nothing recorded)
  for n in "${NODES[@]}"; do
    case "$n" in
      recorder) ;;
      plant) if [ "$COMPOSED" = 1 ]; then senders+=(chain_node); else senders+=(plant); fi ;;
      *) senders+=("$n") ;;
    esac
  done
  balloon loss "$OUT" --expect "$(IFS=,; echo "${senders[*]}")" > "$OUT/logs/loss.log" 2>&1 || loss_rc=$?
  sed 's/^balloon loss: /sil.sh: /' "$OUT/logs/loss.log"
  [ "$loss_rc" = 0 ] || { echo "sil.sh: the bag does not hold every message sent (above; $OUT/logs/loss.log)" >&2; rc=1; }
fi

if [ "$ANALYSIS" = 1 ]; then
  # metrics.json appears complete or not at all (written beside, then renamed)
  if balloon analyze "$OUT/bag" --out "$OUT/report" --json > "$OUT/.metrics.json.part" 2> "$OUT/logs/analysis.log" \
      && mv "$OUT/.metrics.json.part" "$OUT/metrics.json"; then
    echo "sil.sh: report: $OUT/report/report.html (metrics: $OUT/metrics.json)"
  else
    rm -f "$OUT/.metrics.json.part"
    why="$(grep -v '^\s*$' "$OUT/logs/analysis.log" 2>/dev/null | tail -n 1)"
    echo "sil.sh: analysis failed: ${why:-no space left to write the metrics?}; see $OUT/logs/analysis.log" >&2
    rc=1
  fi
fi
exit "$rc"
