#!/usr/bin/env bash
# Actors on another machine: N actor processes that reach a learner started with
# `deploy/launch.sh --listen tcp/ADDR:PORT` over Zenoh.
#
#   deploy/actors.sh --connect tcp/HOST:PORT --join DIR [--actors N] [--run-id ID]
#                    [--first-id K] [--log-dir DIR] [--debug]
#
# --join is a copy of the learner's RUN/remote/ folder (secret, config.toml, run-id); keep it
# private (the secret must be mode 0600). --run-id, if given, must be the folder's. Actor ids are
# K..K+N-1 (default K = 100, so they never collide with the learner host's local actors 0..15;
# give each actor host its own range). Logs and episode ledgers go to --log-dir (default
# runs/remote-<run id>). Installs what is missing and builds erher-actor first. Restarts an actor
# that dies (backoff 1, 2, 4, 8, 16 s; gives up at the 6th death within 30 s), forwards
# Ctrl-C/SIGTERM, and runs until signalled: a lost link or a restarted learner needs no restart.
set -euo pipefail
# Read whole before it runs (the braces): an edit while it runs changes nothing of this run.
{
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

connect=""; join=""; actors=1; run_id=""; first=100; log_dir=""; profile=release
while (($#)); do
  case "$1" in
    --debug) profile=debug; shift; continue ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    --connect|--join|--actors|--run-id|--first-id|--log-dir) ;;
    *) echo "actors: unknown flag $1 (see --help)" >&2; exit 2 ;;
  esac
  [ $# -ge 2 ] && [ -n "$2" ] || { echo "actors: $1 needs a value (see --help)" >&2; exit 2; }
  case "$1" in
    --connect) connect="$2" ;;
    --join) join="$2" ;;
    --actors) actors="$2" ;;
    --run-id) run_id="$2" ;;
    --first-id) first="$2" ;;
    --log-dir) log_dir="$2" ;;
  esac
  shift 2
done
[ -n "$connect" ] || { echo "actors: --connect tcp/HOST:PORT is required (the learner's --listen)" >&2; exit 2; }
[ -n "$join" ] || { echo "actors: --join DIR is required (a copy of the learner's RUN/remote/)" >&2; exit 2; }
for f in secret config.toml run-id; do
  [ -f "$join/$f" ] || { echo "actors: --join $join: no $f there (copy the learner's RUN/remote/ folder)" >&2; exit 2; }
done
[[ "$actors" =~ ^[1-9][0-9]?$ ]] && ((10#$actors <= 64)) || { echo "actors: --actors must be 1..64, got $actors" >&2; exit 2; }
[[ "$first" =~ ^[0-9]{1,9}$ ]] || { echo "actors: --first-id must be a number, got $first" >&2; exit 2; }
actors=$((10#$actors)); first=$((10#$first))
join_run=$(cat "$join/run-id")
# The run id names folders and shared-memory files: checked (as the binaries check it) before use.
[[ "$join_run" =~ ^[A-Za-z0-9-]{1,32}$ ]] || {
  echo "actors: --join $join: run-id holds \"$join_run\", expected 1 to 32 ASCII letters, digits or '-'" >&2; exit 2; }
if [ -n "$run_id" ] && [ "$run_id" != "$join_run" ]; then
  echo "actors: --run-id $run_id, but $join is for run $join_run" >&2; exit 2
fi
run_id=$join_run
[ -n "$log_dir" ] || log_dir="runs/remote-$run_id"
mkdir -p "$log_dir/ledger"

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
cargo_flags=(--quiet); [ "$profile" = release ] && cargo_flags+=(--release)
# The same package selection as launch.sh, with the remote transport (deploy/cargo-features.sh).
# shellcheck source=cargo-features.sh
source deploy/cargo-features.sh
erher_build "$profile" 1 "${cargo_flags[@]}" -p erher-learner -p erher-actor --bins
bin="${CARGO_TARGET_DIR:-$repo/target}/$profile"

declare -A actor_pid=(); declare -A deaths=(); declare -A started=(); stopping=0; failed=0
stop_all() {
  stopping=1
  for p in "${actor_pid[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
}
trap 'echo "actors: stopping (signal)" >&2; stop_all' INT TERM

start_actor() {
  local i=$1
  "$bin/erher-actor" run --run-id "$run_id" --config "$join/config.toml" --actor-id "$i" \
    --connect "$connect" --secret "$join/secret" --ledger "$log_dir/ledger" >>"$log_dir/actor-$i.log" 2>&1 &
  actor_pid[$i]=$!
  started[$i]=$SECONDS
}
for i in $(seq "$first" $((first + actors - 1))); do start_actor "$i"; deaths[$i]=0; done
echo "actors: run $run_id: $actors actor(s) (ids $first..$((first + actors - 1))) connecting to $connect; logs in $log_dir" >&2

while ((!stopping)); do
  for i in "${!actor_pid[@]}"; do
    p=${actor_pid[$i]}
    if ! kill -0 "$p" 2>/dev/null; then
      rc=0; wait "$p" || rc=$?
      ((stopping)) && continue
      if ((rc == 2)); then
        echo "actors: actor $i refused its input (exit 2, see $log_dir/actor-$i.log); not restarting it" >&2
        unset "actor_pid[$i]"; failed=1; continue
      fi
      (( SECONDS - ${started[$i]} > 30 )) && deaths[$i]=0
      deaths[$i]=$(( ${deaths[$i]} + 1 ))
      if (( ${deaths[$i]} > 5 )); then
        echo "actors: actor $i died ${deaths[$i]} times (last exit $rc); giving up on it" >&2
        unset "actor_pid[$i]"; failed=1; continue
      fi
      delay=$(( 1 << (${deaths[$i]} - 1) ))
      echo "actors: actor $i exited ($rc); restarting in ${delay}s (death ${deaths[$i]})" >&2
      sleep "$delay"; start_actor "$i"
    fi
  done
  ((${#actor_pid[@]})) || { echo "actors: no actor left" >&2; failed=1; break; }
  sleep 0.5
done
for p in "${actor_pid[@]}"; do
  for _ in $(seq 1 100); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
  kill -KILL "$p" 2>/dev/null || true; wait "$p" 2>/dev/null || true
done
echo "actors: stopped; ledgers in $log_dir/ledger" >&2
exit $failed
}
