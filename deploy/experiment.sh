#!/usr/bin/env bash
# The reproduction grid: every (threshold, seed) of a task, one run after another, then the
# summary table and the comparison plot (the paper's Fig. 3 for one task).
#
#   deploy/experiment.sh --task T --seeds S --thresholds none,0.1,0.2,0.3 [--rule paper|released-code]
#                        [--budget ENV_STEPS] [--mode distributed|serial] [--actors N] [--out DIR]
#                        [--first-seed K] [--debug]
#
# --seeds S runs seeds K..K+S-1 (K = --first-seed, default 0); thresholds are distances (the
# paper's -0.3 is 0.3), `none` is plain HER. Runs go to DIR/<label>-s<seed>/ (labels HER,
# ER_HER_0.3, ...), each run's console output to DIR/<label>-s<seed>.out; a run that already has
# summary.json is kept, an unfinished one is moved aside and redone. Then `erher-learner summarize`
# writes DIR/summary.md, summary.csv and comparison.png, and the best run of each group is
# rendered to DIR/<label>-best.gif. Default DIR: runs/grid-<task>-<time>.
# --mode distributed (default) uses deploy/launch.sh; serial uses `erher-learner serial`.
# Exits 2 on bad flags, 1 if any run failed (after summarizing the runs that finished).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

die() { echo "experiment: $*" >&2; exit 2; }
task=""; seeds=""; first_seed=0; thresholds=""; rule=paper; budget=""; mode=distributed; actors=""
out=""; profile=release
while (($#)); do
  case "$1" in
    --task|--seeds|--first-seed|--thresholds|--rule|--budget|--mode|--actors|--out)
      [ $# -ge 2 ] || die "$1 needs a value"
      case "$1" in
        --task) task="$2" ;; --seeds) seeds="$2" ;; --first-seed) first_seed="$2" ;;
        --thresholds) thresholds="$2" ;; --rule) rule="$2" ;; --budget) budget="$2" ;;
        --mode) mode="$2" ;; --actors) actors="$2" ;; --out) out="$2" ;;
      esac
      shift 2 ;;
    --debug) profile=debug; shift ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) die "unknown flag $1 (see --help)" ;;
  esac
done

[ -n "$task" ] || die "--task is required (e.g. --task fetch-reach)"
# shellcheck source=task-config.sh
source deploy/task-config.sh
config=$(task_config "$task") || exit 2
task=$(basename "$config" .toml)
[ -n "$seeds" ] || die "--seeds is required (the number of seeds, e.g. --seeds 5)"
[[ "$seeds" =~ ^[0-9]+$ ]] && ((seeds >= 1 && seeds <= 100)) || die "--seeds must be a count 1..100, got $seeds"
[[ "$first_seed" =~ ^[0-9]+$ ]] || die "--first-seed must be a non-negative integer, got $first_seed"
[ -n "$thresholds" ] || die "--thresholds is required (e.g. --thresholds none,0.1,0.2,0.3)"
case "$rule" in paper|released-code) ;; *) die "--rule must be paper or released-code, got $rule" ;; esac
case "$mode" in serial|distributed) ;; *) die "--mode must be serial or distributed, got $mode" ;; esac
if [ -n "$budget" ]; then
  [[ "$budget" =~ ^[0-9]+$ ]] && ((budget >= 1)) || die "--budget must be a positive number of env steps, got $budget"
fi
if [ -n "$actors" ]; then
  [[ "$actors" =~ ^[0-9]+$ ]] && ((actors >= 1 && actors <= 16)) || die "--actors must be 1..16, got $actors"
  [ "$mode" = distributed ] || echo "experiment: note: --actors is ignored in --mode serial" >&2
fi
IFS=',' read -r -a thr_list <<< "$thresholds"
((${#thr_list[@]})) || die "--thresholds is empty"
declare -A seen=()
for t in "${thr_list[@]}"; do
  if [ "$t" != none ]; then
    [[ "$t" =~ ^[0-9]*\.?[0-9]+$ ]] || die "--thresholds: \`$t\` is not a positive distance or none (the paper's -0.3 is 0.3)"
    awk -v t="$t" 'BEGIN { exit !(t > 0) }' || die "--thresholds: $t must be above 0"
  fi
  [ -z "${seen[$t]:-}" ] || die "--thresholds: $t is listed twice"
  seen[$t]=1
done
[ -n "$out" ] || out="runs/grid-$task-$(date +%Y%m%d-%H%M%S)"
[[ "$out" != *,* ]] || die "--out must not contain a comma: $out"

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
cargo_flags=(--quiet); [ "$profile" = release ] && cargo_flags+=(--release)
cargo build "${cargo_flags[@]}" -p erher-learner --bins
bin="${CARGO_TARGET_DIR:-$repo/target}/$profile"
mkdir -p "$out"

child=""
trap 'echo "experiment: stopping (signal)" >&2; [ -n "$child" ] && kill -TERM "$child" 2>/dev/null; exit 130' INT TERM

label_of() { if [ "$1" = none ]; then echo HER; else echo "ER_HER $1${2:+ ($2)}"; fi; }
dir_of() { if [ "$1" = none ]; then echo HER; else echo "ER_HER_$1"; fi; }

total=$(( ${#thr_list[@]} * seeds )); n=0; failed=0
declare -A group_dirs=()
for t in "${thr_list[@]}"; do
  for ((s = first_seed; s < first_seed + seeds; s++)); do
    n=$((n + 1))
    name="$(dir_of "$t")-s$s"; dir="$out/$name"; log="$out/$name.out"
    if [ -f "$dir/summary.json" ]; then
      echo "experiment: [$n/$total] $name: already done, kept" >&2
      group_dirs[$t]="${group_dirs[$t]:+${group_dirs[$t]},}$dir"
      continue
    fi
    if [ -e "$dir" ]; then
      aside="$dir.incomplete-$(date +%s)"
      echo "experiment: [$n/$total] $name: unfinished run moved to $aside" >&2
      mv "$dir" "$aside"
    fi
    args=(--seed "$s" --threshold "$t")
    [ "$t" != none ] && args+=(--rule "$rule")
    [ -n "$budget" ] && args+=(--env-steps "$budget")
    echo "experiment: [$n/$total] $name: running ($mode)" >&2
    start=$(date +%s); rc=0
    if [ "$mode" = serial ]; then
      "$bin/erher-learner" serial --config "$config" --task "$task" --run-dir "$dir" "${args[@]}" >"$log" 2>&1 &
    else
      launch=(--task "$task" --run-dir "$dir" --no-render "${args[@]}")
      [ -n "$actors" ] && launch+=(--actors "$actors")
      [ "$profile" = debug ] && launch+=(--debug)
      bash deploy/launch.sh "${launch[@]}" >"$log" 2>&1 &
    fi
    child=$!
    wait "$child" || rc=$?
    child=""
    if ((rc == 0)) && [ -f "$dir/summary.json" ]; then
      final=$(sed -n 's/.*"final_eval_success": *\([^,]*\),*/\1/p' "$dir/summary.json")
      echo "experiment: [$n/$total] $name: done in $(( $(date +%s) - start )) s, final eval success $final" >&2
      group_dirs[$t]="${group_dirs[$t]:+${group_dirs[$t]},}$dir"
    else
      failed=$((failed + 1))
      echo "experiment: [$n/$total] $name: FAILED (exit $rc); last lines of $log:" >&2
      tail -n 5 "$log" | sed 's/^/    /' >&2
    fi
  done
done

labels=()
for t in "${thr_list[@]}"; do
  [ -n "${group_dirs[$t]:-}" ] || continue
  r=""; [ "$rule" = released-code ] && r=released-code
  labels+=(--label "$(label_of "$t" "$r")=${group_dirs[$t]}")
done
if ((${#labels[@]} == 0)); then
  echo "experiment: no run finished; nothing to summarize" >&2
  exit 1
fi
"$bin/erher-learner" summarize --out "$out" "${labels[@]}"
echo "experiment: table: $out/summary.md"
echo "experiment: plot:  $out/comparison.png"
# The best run of each group (highest final eval success, the first on ties) as an animated GIF.
for t in "${thr_list[@]}"; do
  [ -n "${group_dirs[$t]:-}" ] || continue
  best=""; best_final=-1
  IFS=, read -r -a dirs <<<"${group_dirs[$t]}"
  for d in "${dirs[@]}"; do
    f=$(sed -n 's/.*"final_eval_success": *\([0-9.eE+-]*\).*/\1/p' "$d/summary.json" | head -n1)
    [ -n "$f" ] || continue
    if awk -v a="$f" -v b="$best_final" 'BEGIN { exit !(a > b) }'; then best=$d; best_final=$f; fi
  done
  [ -n "$best" ] && [ -f "$best/policy/policy.json" ] || continue
  gif="$out/$(dir_of "$t")-best.gif"
  if "$bin/erher-actor" render --checkpoint "$best" --episodes 3 --out "$gif" >/dev/null 2>"$gif.log"; then
    echo "experiment: best run of $(dir_of "$t") ($best, final $best_final): $gif"
    rm -f "$gif.log"
  else
    echo "experiment: rendering $best failed (see $gif.log)" >&2
  fi
done
if ((failed)); then
  echo "experiment: $failed of $total runs failed (see the .out files in $out)" >&2
  exit 1
fi
