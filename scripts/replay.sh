#!/usr/bin/env bash
# Lock-step replay of a recorded SIL flight through fresh flight software (regression test).
#
# Usage: scripts/replay.sh BAG [options]     (BAG: a SIL run's DIR/bag, from scripts/sil.sh)
#   --params-dir DIR     parameter files of the flight (default: BAG/../params)
#   --out DIR            replay directory (default: BAG/../replay-<UTC time>)
#   --set NAME=VALUE     override a flight-software parameter (repeatable), e.g.
#                        --set controller.accel_max=0.3 (the replay then shows where it diverges)
#   --domain-id N        ROS_DOMAIN_ID (default: a free one, held with sil.sh's lock files)
#   --tick-timeout S     wall seconds to wait for the controller's command of a tick (30)
#   --json               print the JSON report on stdout (the summary goes to stderr)
#   -h, --help           this text
# Republishes the recorded sensor, actuator-state and clock messages (the bag's own bytes) tick by
# tick into fresh controller and arbiter nodes, waiting for each tick's command, records their
# outputs (OUT/bag) and compares /actuator/command, /estimator/state, /controller/status,
# /drop/status and /drop/release with the original, bit for bit, and checks that OUT/bag holds
# every message played and published (per topic in OUT/replay.json, bag_accounting).
# Exit code: 0 identical and nothing lost, 1 divergence (first one printed), node failure or a
# replay bag missing messages (topic and count printed), 2 bad input (no bag, no parameter
# files, missing topics, an --out that cannot be written), 130 interrupted (every child stopped).
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
usage() { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "${BASH_SOURCE[0]}"; }
for a in "$@"; do
  case "$a" in -h|--help) usage; exit 0 ;; esac
done
[ $# -ge 1 ] || { usage >&2; exit 2; }

# shellcheck disable=SC1091
set +u  # colcon's setup scripts read unset variables
. "$ROOT/scripts/env.sh" || { echo "replay.sh: the workspace is not set up: run scripts/setup.sh" >&2; exit 2; }
set -u
command -v balloon >/dev/null || { echo "replay.sh: 'balloon' is not on PATH: run scripts/setup.sh" >&2; exit 2; }
export PYTHONUNBUFFERED=1
# exec: SIGINT reaches `balloon replay` directly, which stops every node it started
exec balloon replay "$@"
