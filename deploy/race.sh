#!/usr/bin/env bash
# The race: wall time and env steps to a target success, per seed, with a task's config.
#
#   deploy/race.sh [--task T | --config FILE] [--target X] [--seeds N] [--first-seed K]
#                  [--actors N] [--baseline] [--max-env-steps N] [--out DIR] [-- extra launch.sh flags]
#
# Runs deploy/launch.sh once per seed K..K+N-1 (default K = 0) with configs/<task>.toml or
# --config FILE (a tuned config, say), --target-success X and the config's precision and
# threads, and prints, per seed, the wall seconds and env steps at the first epoch whose
# evaluation (train.eval_episodes deterministic episodes of that epoch's
# final weights, as baselines) reaches the target, the sustained point, the precision and the
# CPU, then the median. --baseline also runs the old 1-CPU regime (workers_equivalent 1, fp32)
# on the same seeds and prints the env-steps ratio. Every seed that ran is reported.
# Defaults: fetch-push, target 0.9, 2 seeds, 1 actor, budget 2,000,000 env steps per run.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

task=""; config=""; target=0.9; seeds=2; first_seed=0; actors=1; baseline=0; max_steps=2000000; out=""
extra=()
while (($#)); do
  case "$1" in
    --baseline) baseline=1; shift; continue ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    --task|--config|--target|--seeds|--first-seed|--actors|--max-env-steps|--out) ;;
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
[ -n "$out" ] || out="runs/race-$task-$(date +%Y%m%d-%H%M%S)"
mkdir -p "$out"

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
# shellcheck source=cargo-features.sh
source deploy/cargo-features.sh
erher_build release 0 --quiet --release -p erher-learner -p erher-actor --bins
bin="${CARGO_TARGET_DIR:-$repo/target}/release"

run_group() {  # name, then extra learner flags
  local name=$1; shift
  local dirs=()
  for s in $(seq "$first_seed" $((first_seed + seeds - 1))); do
    local dir="$out/$name-s$s"
    echo "race: $name seed $s → $dir" >&2
    local t0=$SECONDS
    deploy/launch.sh --task "$task" "${config_args[@]}" --seed "$s" --actors "$actors" --target-success "$target" \
      --env-steps "$max_steps" --run-dir "$dir" --no-render "$@" "${extra[@]}" >"$dir.launch.log" 2>&1 \
      || echo "race: $name seed $s: launch.sh failed (see $dir.launch.log)" >&2
    echo "race: $name seed $s took $((SECONDS - t0)) s end to end (launcher included)" >&2
    dirs+=("$dir")
  done
  local IFS=,
  labels+=(--label "$name=${dirs[*]}")
}

labels=()
run_group erher
((baseline)) && run_group baseline --workers-equivalent 1 --precision fp32
"$bin/erher-learner" race-report --target "$target" "${labels[@]}" | tee "$out/race.txt"
echo "race: report in $out/race.txt"
