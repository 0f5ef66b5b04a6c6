#!/usr/bin/env bash
# The race: wall time and env steps to a target success, per seed, with a task's config.
#
#   deploy/race.sh [--task T | --config FILE] [--target X] [--seeds N] [--first-seed K]
#                  [--actors N] [--baseline] [--max-env-steps N] [--out DIR] [--name NAME]
#                  [--results DIR [--commit]] [--bin DIR] [-- extra launch.sh flags]
#
# Runs deploy/launch.sh once per seed K..K+N-1 (default K = 0) with configs/<task>.toml or
# --config FILE (a tuned config, say), --target-success X and the config's precision and
# threads, and prints, per seed, the wall seconds and env steps at the first epoch whose
# evaluation (train.eval_episodes deterministic episodes of that epoch's
# final weights, as baselines) reaches the target, the sustained point, the precision and the
# CPU, then the median. --baseline also runs the old 1-CPU regime (workers_equivalent 1, fp32)
# on the same seeds and prints the env-steps ratio. Every seed that ran is reported.
# --name NAME labels the runs (NAME-s<seed>; default erher), e.g. one candidate of a search
# whose settings come after `--` (`-- --set train.updates_per_cycle=20 --wall-secs 1800`).
# --results DIR keeps each finished run (its config.toml, metrics.csv and summary.json) in
# DIR/NAME-s<seed>/ and DIR/race.txt, the report over every run kept there (all names); a seed
# already kept is not run again, so a search spread over sessions is the same command again. A
# run cut short (a signal, a closed session) is not kept and runs again from zero: its wall time
# would not be one run's. --commit commits DIR to git after each kept run. --bin DIR runs the
# binaries in DIR instead of building them.
# Defaults: fetch-push, target 0.9, 2 seeds, 1 actor, budget 2,000,000 env steps per run.
set -euo pipefail
# Read whole before it runs (the braces): an edit while it runs changes nothing of this run.
{
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

task=""; config=""; target=0.9; seeds=2; first_seed=0; actors=1; baseline=0; max_steps=2000000; out=""
name=erher; results=""; commit=0; prebuilt=""
extra=()
while (($#)); do
  case "$1" in
    --baseline) baseline=1; shift; continue ;;
    --commit) commit=1; shift; continue ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    --task|--config|--target|--seeds|--first-seed|--actors|--max-env-steps|--out|--name|--results|--bin) ;;
    *) echo "race: unknown flag $1 (see --help)" >&2; exit 2 ;;
  esac
  [ $# -ge 2 ] && [ -n "$2" ] || { echo "race: $1 needs a value (see --help)" >&2; exit 2; }
  case "$1" in
    --task) task="$2" ;;
    --config) config="$2" ;;
    --first-seed) first_seed="$2" ;;
    --target) target="$2" ;;
    --seeds) seeds="$2" ;;
    --actors) actors="$2" ;;
    --max-env-steps) max_steps="$2" ;;
    --out) out="$2" ;;
    --name) name="$2" ;;
    --results) results="$2" ;;
    --bin) prebuilt="$2" ;;
  esac
  shift 2
done
[[ "$seeds" =~ ^[1-9][0-9]?$ ]] || { echo "race: --seeds must be 1..99, got $seeds" >&2; exit 2; }
[[ "$first_seed" =~ ^(0|[1-9][0-9]{0,8})$ ]] || { echo "race: --first-seed must be a whole number, got $first_seed" >&2; exit 2; }
config_args=()
if [ -n "$config" ]; then
  [ -f "$config" ] || { echo "race: --config $config: no such file" >&2; exit 2; }
  config_args=(--config "$config")
  # The task comes from the file (launch.sh refuses a --task that contradicts it).
  [ -n "$task" ] || task=$(sed -n 's/^task *= *"\([a-z-]*\)".*/\1/p' "$config" | head -n1)
  [ -n "$task" ] || { echo "race: --config $config: no task = \"...\" line" >&2; exit 2; }
fi
[ -n "$task" ] || task=fetch-push
[[ "$max_steps" =~ ^[1-9][0-9]*$ ]] || { echo "race: --max-env-steps must be a positive integer, got $max_steps" >&2; exit 2; }
python3 -c "import sys; t=float(sys.argv[1]); sys.exit(0 if 0 < t <= 1 else 1)" "$target" 2>/dev/null \
  || { echo "race: --target must be a success level in (0, 1], got $target" >&2; exit 2; }
[[ "$name" =~ ^[A-Za-z0-9_.+]+$ && "$name" != baseline ]] \
  || { echo "race: --name must be letters, digits and _ . + (not baseline, --baseline's), got $name" >&2; exit 2; }
((commit == 0)) || [ -n "$results" ] || { echo "race: --commit needs --results DIR" >&2; exit 2; }
if [ -n "$prebuilt" ] && ! { [ -x "$prebuilt/erher-learner" ] && [ -x "$prebuilt/erher-actor" ]; }; then
  echo "race: --bin $prebuilt: expected a folder with the erher-learner and erher-actor binaries" >&2; exit 2
fi
[ -n "$out" ] || out="runs/race-$task-$(date +%Y%m%d-%H%M%S)"
mkdir -p "$out"
[ -z "$results" ] || mkdir -p "$results"

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
# shellcheck source=cargo-features.sh
source deploy/cargo-features.sh
if [ -n "$prebuilt" ]; then
  bin="$(cd "$prebuilt" && pwd)"
else
  # With `-- --listen ...` the remote transport too, as launch.sh would build it.
  remote=0; [[ " ${extra[*]} " == *" --listen "* ]] && remote=1
  erher_build release "$remote" --quiet --release -p erher-learner -p erher-actor --bins
  bin="${CARGO_TARGET_DIR:-$repo/target}/release"
fi
# Ctrl-C or SIGTERM stops the launch under way (launch.sh forwards it to its learner and actors,
# which write their final checkpoint) and then this script, instead of going on to the next seed.
stopping=0; launch_pid=""
trap 'stopping=1; [ -z "$launch_pid" ] || kill -TERM "$launch_pid" 2>/dev/null || true' INT TERM

finished() {  # a run that ended by itself (not by a signal)
  [ -f "$1/summary.json" ] \
    && grep -Eq '"stop_reason": *"(env-steps-budget|episodes-budget|wall-time-budget|target-success|solved)"' "$1/summary.json"
}

# The report over every run kept in --results, one group per name (folders NAME-s<seed>).
results_report() {
  local groups=() g d
  declare -A members=()
  for d in "$results"/*/; do
    d=${d%/}
    [[ "$(basename "$d")" =~ ^(.+)-s([0-9]+)$ ]] && [ -f "$d/summary.json" ] || continue
    g=${BASH_REMATCH[1]}
    [ -n "${members[$g]:-}" ] || groups+=("$g")
    members[$g]="${members[$g]:+${members[$g]},}$d"
  done
  ((${#groups[@]})) || return 0
  local args=()
  for g in "${groups[@]}"; do args+=(--label "$g=${members[$g]}"); done
  "$bin/erher-learner" race-report --target "$target" "${args[@]}" >"$results/race.txt.tmp"
  mv "$results/race.txt.tmp" "$results/race.txt"
}

# Commits DIR, retrying while another git command (a grid's own commit) holds the index.
commit_results() {
  local i
  for i in 1 2 3 4 5 6 7 8 9 10; do
    git add -- "$results" 2>/dev/null || true
    git diff --cached --quiet -- "$results" && return 0  # nothing new to commit
    if git commit -q -m "race: $1 seed $2 ($task, target $target)" -- "$results" >/dev/null 2>&1; then
      echo "race: committed $results/$1-s$2" >&2; return 0
    fi
    sleep 3
  done
  echo "race: could not commit $results/$1-s$2 (the run is kept there; commit it by hand)" >&2
}

run_group() {  # name, then extra learner flags
  local name=$1; shift
  local dirs=()
  for s in $(seq "$first_seed" $((first_seed + seeds - 1))); do
    local dir="$out/$name-s$s" kept="${results:+$results/$name-s$s}"
    if [ -n "$kept" ] && [ -f "$kept/summary.json" ]; then
      echo "race: $name seed $s: kept in $kept (not run again)" >&2
      dirs+=("$kept"); continue
    fi
    echo "race: $name seed $s → $dir" >&2
    local t0=$SECONDS rc=0
    bash deploy/launch.sh --task "$task" "${config_args[@]}" --seed "$s" --actors "$actors" --target-success "$target" \
      --env-steps "$max_steps" --run-dir "$dir" --no-render --bin "$bin" "$@" "${extra[@]}" >"$dir.launch.log" 2>&1 &
    launch_pid=$!
    # A trapped signal ends `wait` early: wait again until the launcher has really ended.
    while :; do
      rc=0; wait "$launch_pid" || rc=$?
      kill -0 "$launch_pid" 2>/dev/null || break
    done
    launch_pid=""
    if ((stopping || rc == 130)) || grep -Eq '"stop_reason": *"signal"' "$dir/summary.json" 2>/dev/null; then
      echo "race: $name seed $s stopped by a signal (not kept); stopping" >&2
      exit 130
    fi
    ((rc == 0)) || echo "race: $name seed $s: launch.sh failed (exit $rc; see $dir.launch.log)" >&2
    echo "race: $name seed $s took $((SECONDS - t0)) s end to end (launcher included)" >&2
    if [ -n "$kept" ]; then
      if finished "$dir"; then
        mkdir -p "$kept.tmp"
        cp "$dir/config.toml" "$dir/metrics.csv" "$dir/summary.json" "$kept.tmp/"
        rm -rf "$kept"; mv "$kept.tmp" "$kept"
        results_report
        echo "race: $name seed $s kept in $kept" >&2
        ((commit)) && commit_results "$name" "$s"
        dirs+=("$kept"); continue
      fi
      echo "race: $name seed $s did not finish (cut short): not kept; it runs again from zero next time" >&2
    fi
    dirs+=("$dir")
  done
  local IFS=,
  labels+=(--label "$name=${dirs[*]}")
}

labels=()
run_group "$name"
# The old 1-CPU regime with the same `--` flags: named after the group when --name is given, so a
# search's kept baselines do not stand in for each other's.
base_name=baseline; [ "$name" = erher ] || base_name="${name}_baseline"
((baseline)) && run_group "$base_name" --workers-equivalent 1 --precision fp32
"$bin/erher-learner" race-report --target "$target" "${labels[@]}" | tee "$out/race.txt"
echo "race: report in $out/race.txt${results:+; every run kept in $results: $results/race.txt}"
exit 0
}
