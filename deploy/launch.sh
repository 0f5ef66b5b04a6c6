#!/usr/bin/env bash
# The main job: trains a task with one learner and N actor processes over iceoryx2.
#
#   deploy/launch.sh [--task T] [--actors N] [--threshold X|none] [--config FILE] [--seed S]
#                    [--env-steps N] [--episodes N] [--wall-secs S] [--run-dir DIR]
#                    [--target-success X] [--threads N] [--precision auto|fp32|bf16]
#                    [--workers-equivalent N] [--rule R] [--her-mode M] [--debug]
#                    [--resume RUN_DIR] [--no-render] [--listen tcp/ADDR:PORT] [--set KEY=VALUE]...
#                    [--bin DIR]
#
# Defaults: FetchReach, N = max(1, cores - 1) actors, configs/<task>.toml, a new folder under
# runs/. With --config FILE the task is the file's (a --task that contradicts it is an error).
# Installs what is missing (deploy/setup.sh) and builds the release binaries first; --bin DIR
# runs the erher-learner and erher-actor in DIR instead and builds nothing (deploy/experiment.sh
# passes its grid's own copy, so that an edit or rebuild while a grid runs changes none of its
# runs, resumed ones included).
# Forwards Ctrl-C/SIGTERM to every child, restarts an actor that dies (with backoff 1, 2, 4, 8,
# 16 s; gives up at the 6th death within 30 s of its start), exits non-zero if any part failed,
# and removes the run's shared memory. At the end it plots RUN/curve.png and renders 3 episodes
# of the trained policy into RUN/policy.gif (unless --no-render).
# --listen also takes actors on other machines over Zenoh (nothing listens without it): it makes
# the run's secret and a join folder RUN/remote/ (secret, config.toml, run-id) to copy to each
# actor host, which runs deploy/actors.sh --connect tcp/ADDR:PORT --join DIR --actors N.
# With --listen, --actors 0 (only remote actors) is allowed, and --resume keeps the run id and
# secret, so remote actors carry on without a restart.
# --set KEY=VALUE overrides one config key (repeatable; see `erher-learner train --help`).
set -euo pipefail
# Read whole before it runs (the braces): an edit while it runs changes nothing of this run.
{
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

task=""; actors=""; config=""; run_dir=""; profile=release; resume=""; render=1; listen=""; prebuilt=""
learner_args=()
value_flags="--task --actors --config --run-dir --resume --threshold --seed --env-steps --episodes --wall-secs \
--target-success --threads --rule --her-mode --precision --workers-equivalent --listen --set --bin"
while (($#)); do
  case "$1" in
    --debug) profile=debug; shift; continue ;;
    --no-render) render=0; shift; continue ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
  esac
  [[ " $value_flags " == *" $1 "* ]] || { echo "launch: unknown flag $1 (see --help)" >&2; exit 2; }
  [ $# -ge 2 ] && [ -n "$2" ] || { echo "launch: $1 needs a value (see --help)" >&2; exit 2; }
  case "$1" in
    --task) task="$2" ;;
    --actors) actors="$2" ;;
    --config) config="$2" ;;
    --run-dir) run_dir="$2" ;;
    --resume) resume="$2" ;;
    --listen) listen="$2" ;;
    --bin) prebuilt="$2" ;;
    *) learner_args+=("$1" "$2") ;;
  esac
  shift 2
done
if [ -z "$actors" ]; then actors=$(( $(nproc) - 1 )); ((actors >= 1)) || actors=1; fi
# Decimal only (a leading zero would be octal to bash arithmetic).
if [ -n "$listen" ] && [ "$actors" = 0 ]; then :
else
  [[ "$actors" =~ ^[1-9][0-9]?$ ]] && ((10#$actors <= 16)) || { echo "launch: --actors must be 1..16, got $actors (0 only with --listen)" >&2; exit 2; }
fi
actors=$((10#$actors))
refuse_occupied() {  # a new run in a folder that holds one (checked again under the flock below)
  if [ -z "$resume" ] && [ -n "$run_dir" ] && [ -e "$run_dir/config.toml" ]; then
    echo "launch: --run-dir $run_dir already holds a run; pick another folder or continue it with --resume $run_dir" >&2
    exit 2
  fi
}
refuse_occupied
if [ -n "$resume" ] && { [ -n "$config" ] || [ -n "$task" ] || [ -n "$run_dir" ]; }; then
  echo "launch: --resume $resume continues that run with its own config, task and folder; drop --config, --task and --run-dir" >&2
  exit 2
fi
if [ -n "$config" ] && [ ! -f "$config" ]; then echo "launch: --config $config: no such file" >&2; exit 2; fi
if [ -n "$prebuilt" ] && ! { [ -x "$prebuilt/erher-learner" ] && [ -x "$prebuilt/erher-actor" ]; }; then
  echo "launch: --bin $prebuilt: expected a folder with the erher-learner and erher-actor binaries" >&2; exit 2
fi

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
if [ -n "$resume" ]; then
  [ -f "$resume/config.toml" ] || { echo "launch: --resume $resume: no config.toml there (not a run folder)" >&2; exit 2; }
  run_dir="$resume"
  config="$resume/config.toml"  # the task below comes from the run's own config
elif [ -z "$config" ]; then
  # shellcheck source=task-config.sh
  source deploy/task-config.sh
  config=$(task_config "${task:-fetch-reach}") || exit 2
  task=$(basename "$config" .toml)
fi
# The task comes from the config file; --task only confirms it (the learner refuses a mismatch).
task_args=(); [ -n "$task" ] && task_args=(--task "$task")
[ -n "$task" ] || task=$(sed -n 's/^task *= *"\([a-z-]*\)".*/\1/p' "$config" | head -n1)
[ -n "$task" ] || task=run
if [ -n "$prebuilt" ]; then
  bin="$(cd "$prebuilt" && pwd)"
  echo "launch: the binaries in $bin (--bin; nothing built)"
else
  cargo_flags=(--quiet); [ "$profile" = release ] && cargo_flags+=(--release)
  # shellcheck source=cargo-features.sh
  source deploy/cargo-features.sh
  # With --listen the remote transport too (deploy/cargo-features.sh: why it is opt-in).
  erher_build "$profile" "$([ -n "$listen" ] && echo 1 || echo 0)" "${cargo_flags[@]}" -p erher-learner -p erher-actor --bins
  bin="${CARGO_TARGET_DIR:-$repo/target}/$profile"  # where cargo just built them
fi

run_id="r$(date +%s)-$$"
[ -n "$run_dir" ] || run_dir="runs/$task-$(date +%Y%m%d-%H%M%S)-$$"
mkdir -p "$run_dir"
# One launch at a time sets a folder up, until its learner owns it (the learner's .lock): a second
# launch on the same --run-dir waits here and then finds the run, instead of writing its own
# secret and run id into the winner's RUN/remote/ (actors given that folder would be refused).
exec 8<"$run_dir"
flock -w 120 8 || { echo "launch: $run_dir: another launch has been setting it up for 120 s" >&2; exit 2; }
refuse_occupied
remote_args=()
if [ -n "$listen" ]; then
  join="$run_dir/remote"
  # A resumed run keeps its run id and secret: remote actors need no restart.
  if [ -n "$resume" ] && [ -f "$join/run-id" ] && [ -f "$join/secret" ]; then
    run_id=$(cat "$join/run-id")
  else
    mkdir -p "$join"; chmod 700 "$join"
    rm -f "$join/secret"
    "$bin/erher-learner" secret --run-id "$run_id" --out "$join/secret" >/dev/null
    echo "$run_id" >"$join/run-id"
  fi
  remote_args=(--listen "$listen" --secret "$join/secret")
fi

learner_pid=""; declare -A actor_pid=(); declare -A deaths=(); declare -A started=(); failed=0; stopping=0
# Sleeps in the background and waits for it: a trapped signal ends `wait` at once and runs the trap.
# (A foreground `sleep` can miss Ctrl-C: if SIGINT lands between bash's fork and the exec, the child
# absorbs it, sleep exits 0, and bash, seeing no death by SIGINT, never runs the trap.)
pause() { sleep "$1" & wait $! || true; }
stop_all() {
  stopping=1
  for p in "${actor_pid[@]}" $learner_pid; do kill -TERM "$p" 2>/dev/null || true; done
}
trap 'echo "launch: stopping (signal)" >&2; stop_all' INT TERM

if [ -n "$resume" ]; then
  "$bin/erher-learner" train --resume "$resume" --run-id "$run_id" "${remote_args[@]}" "${learner_args[@]}" 8<&- &
  learner_pid=$!
  sleep 1
else
  "$bin/erher-learner" train --config "$config" "${task_args[@]}" --run-id "$run_id" --run-dir "$run_dir" \
    "${remote_args[@]}" "${learner_args[@]}" 8<&- &
  learner_pid=$!
  # Ready when the folder's config.toml exists and its lock names *this* learner: another launch
  # on the same --run-dir may have won the folder, and this one's actors must not join that run.
  for _ in $(seq 1 200); do
    [ -f "$run_dir/config.toml" ] && grep -qx "pid=$learner_pid\( .*\)\?" "$run_dir/.lock" 2>/dev/null && break
    kill -0 "$learner_pid" 2>/dev/null || break
    sleep 0.1
  done
fi
if [ ! -f "$run_dir/config.toml" ] || ! kill -0 "$learner_pid" 2>/dev/null \
    || { [ -z "$resume" ] && ! grep -qx "pid=$learner_pid\( .*\)\?" "$run_dir/.lock" 2>/dev/null; }; then
  wait "$learner_pid" || true
  echo "launch: the learner failed to start (see above)" >&2
  "$bin/erher-learner" clean-run --run-id "$run_id" >/dev/null 2>&1 || true
  # A new run that never got its config.toml: remove what this script made for it (the remote
  # join folder), so the same --run-dir can be used again at once.
  if [ -z "$resume" ] && [ ! -f "$run_dir/config.toml" ]; then
    [ -n "$listen" ] && rm -rf -- "$join"
    rmdir -- "$run_dir" 2>/dev/null || true
  fi
  exit 1
fi

exec 8<&-  # the learner owns the folder now (see the flock above)

start_actor() {
  local i=$1
  "$bin/erher-actor" run --run-id "$run_id" --config "$run_dir/config.toml" --actor-id "$i" \
    --ledger "$run_dir/ledger" >>"$run_dir/actor-$i.log" 2>&1 &
  actor_pid[$i]=$!
  started[$i]=$SECONDS
}
for i in $(seq 0 $((actors - 1))); do start_actor "$i"; deaths[$i]=0; done
echo "launch: run $run_id: learner + $actors actor(s), task $task, folder $run_dir" >&2
if [ -n "$listen" ]; then
  cp "$run_dir/config.toml" "$join/config.toml"
  echo "launch: listening on $listen for remote actors; copy $join/ to each actor host and run there:" >&2
  echo "launch:   deploy/actors.sh --connect $listen --join <copied folder> --actors N" >&2
  echo "launch:   (with this host's address in place of a 0.0.0.0 or [::] listen address)" >&2
fi

while kill -0 "$learner_pid" 2>/dev/null; do
  for i in "${!actor_pid[@]}"; do
    p=${actor_pid[$i]}
    if ! kill -0 "$p" 2>/dev/null; then
      rc=0; wait "$p" || rc=$?
      ((stopping)) && continue
      # An actor that ran for a while before dying starts a fresh backoff series.
      (( SECONDS - ${started[$i]} > 30 )) && deaths[$i]=0
      deaths[$i]=$(( ${deaths[$i]} + 1 ))
      if (( ${deaths[$i]} > 5 )); then
        echo "launch: actor $i died $((deaths[$i])) times (last exit $rc); giving up on it" >&2
        unset "actor_pid[$i]"; failed=1
        continue
      fi
      delay=$(( 1 << (${deaths[$i]} - 1) ))
      echo "launch: actor $i exited ($rc); restarting in ${delay}s (death ${deaths[$i]})" >&2
      pause "$delay"
      ((stopping)) || start_actor "$i"
    fi
  done
  ((${#actor_pid[@]} || actors == 0)) || { echo "launch: no actor left" >&2; failed=1; stop_all; break; }
  pause 0.5
done
# Wait for the learner's own exit (its final checkpoint): a signal interrupts `wait` early.
learner_rc=0
while :; do
  rc=0; wait "$learner_pid" || rc=$?
  if ! kill -0 "$learner_pid" 2>/dev/null; then learner_rc=$rc; break; fi
done
stopping=1
for p in "${actor_pid[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
for p in "${actor_pid[@]}"; do
  for _ in $(seq 1 100); do kill -0 "$p" 2>/dev/null || break; pause 0.1; done
  kill -KILL "$p" 2>/dev/null || true; wait "$p" 2>/dev/null || true
done
"$bin/erher-learner" clean-run --run-id "$run_id" >/dev/null 2>&1 || true
if ((learner_rc != 0)); then echo "launch: learner exited with $learner_rc" >&2; failed=1; fi
echo "launch: results in $run_dir (metrics.csv, summary.json, learner.log, actor-*.log)"
if [ -x "$bin/erher-learner" ] && "$bin/erher-learner" plot --help >/dev/null 2>&1; then
  "$bin/erher-learner" plot --out "$run_dir/curve.png" "$run_dir" >/dev/null 2>&1 \
    && echo "launch: learning curve: $run_dir/curve.png"
fi
# A look at the trained policy: 3 deterministic episodes as an animated GIF (a failure here is
# reported but does not fail the run).
if ((render)) && [ -f "$run_dir/policy/policy.json" ]; then
  if "$bin/erher-actor" render --checkpoint "$run_dir" --episodes 3 --out "$run_dir/policy.gif" \
      >"$run_dir/render.log" 2>&1; then
    echo "launch: rendered the policy: $run_dir/policy.gif"
  else
    echo "launch: rendering the policy failed (see $run_dir/render.log)" >&2
  fi
fi
# The last line: why the run stopped, where it got.
if [ -f "$run_dir/summary.json" ]; then
  field() { sed -n "s/.*\"$1\": *\"\{0,1\}\([^,\"]*\).*/\1/p" "$run_dir/summary.json" | head -n1; }
  why=$(field stop_reason)
  case "$why" in
    solved) why="solved: the evaluation held budget.solved's level, before the budget" ;;
    env-steps-budget) why="env-steps budget used up" ;;
    target-success) why="--target-success reached" ;;
    signal) why="stopped by a signal (resume with --resume $run_dir)" ;;
  esac
  echo "launch: done ($why): $(field env_steps) env steps in $(field wall_secs | cut -d. -f1) s, final eval success $(field final_eval_success)"
fi
# A stop by a signal is not a failure of the run (exit 0; it resumes with --resume): a script
# looping over launches tells it by the summary's stop_reason (deploy/race.sh does).
exit $failed
}
