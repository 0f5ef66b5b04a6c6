#!/usr/bin/env bash
# The race: wall time and env steps to a target success, per seed, with a task's default config.
#
#   deploy/race.sh [--task T] [--target X] [--seeds N] [--actors N] [--baseline]
#                  [--max-env-steps N] [--out DIR] [-- extra launch.sh flags]
#
# Runs deploy/launch.sh once per seed 0..N-1 (configs/<task>.toml, --target-success X, the
# learner's default precision and threads) and prints, per seed, the wall seconds and env steps
# at the first epoch whose evaluation (train.eval_episodes deterministic episodes of that epoch's
# final weights, as baselines) reaches the target, the sustained point, the precision and the
# CPU, then the median. --baseline also runs the old 1-CPU regime (workers_equivalent 1, fp32)
# on the same seeds and prints the env-steps ratio. Every seed that ran is reported.
# Defaults: fetch-push, target 0.9, 2 seeds, 1 actor, budget 2,000,000 env steps per run.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

task=fetch-push; target=0.9; seeds=2; actors=1; baseline=0; max_steps=2000000; out=""
extra=()
while (($#)); do
  case "$1" in
    --baseline) baseline=1; shift; continue ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    --task|--target|--seeds|--actors|--max-env-steps|--out) ;;
    *) echo "race: unknown flag $1 (see --help)" >&2; exit 2 ;;
  esac
  [ $# -ge 2 ] && [ -n "$2" ] || { echo "race: $1 needs a value (see --help)" >&2; exit 2; }
  case "$1" in
    --task) task="$2" ;;
    --target) target="$2" ;;
    --seeds) seeds="$2" ;;
    --actors) actors="$2" ;;
    --max-env-steps) max_steps="$2" ;;
    --out) out="$2" ;;
  esac
  shift 2
done
[[ "$seeds" =~ ^[1-9][0-9]?$ ]] || { echo "race: --seeds must be 1..99, got $seeds" >&2; exit 2; }
[[ "$max_steps" =~ ^[1-9][0-9]*$ ]] || { echo "race: --max-env-steps must be a positive integer, got $max_steps" >&2; exit 2; }
python3 -c "import sys; t=float(sys.argv[1]); sys.exit(0 if 0 < t <= 1 else 1)" "$target" 2>/dev/null \
  || { echo "race: --target must be a success level in (0, 1], got $target" >&2; exit 2; }
[ -n "$out" ] || out="runs/race-$task-$(date +%Y%m%d-%H%M%S)"
mkdir -p "$out"

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
cargo build --quiet --release -p erher-learner -p erher-actor --bins
bin="${CARGO_TARGET_DIR:-$repo/target}/release"

run_group() {  # name, then extra learner flags
  local name=$1; shift
  local dirs=()
  for s in $(seq 0 $((seeds - 1))); do
    local dir="$out/$name-s$s"
    echo "race: $name seed $s → $dir" >&2
    local t0=$SECONDS
    deploy/launch.sh --task "$task" --seed "$s" --actors "$actors" --target-success "$target" \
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
