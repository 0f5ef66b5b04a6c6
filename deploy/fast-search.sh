#!/usr/bin/env bash
# Issue 27's search for a fast FetchPush config: wall time to the first eval >= 0.9 on this
# machine (the learner and 1 actor, 2 for her_u20_h128_a2; deploy/race.sh), one candidate setting after another, each
# run kept in deploy/results/fast-search/<candidate>-s<seed>/ and committed as it finishes.
#
#   deploy/fast-search.sh --stage screen [--candidates a,b,...] [--ranked SPEC] [--no-commit]
#   deploy/fast-search.sh --stage confirm --candidates a,b,c [--ranked SPEC] [--no-commit]
#   deploy/fast-search.sh --status [--ranked SPEC]
#
# screen: every candidate (or those listed) on seed 100, stopped at 1,800 s or 930,000 env steps
# (1.5x plain HER's median 620,000 in this regime: the issue's bound on env steps).
# confirm: the listed candidates on seeds 200, 201, 202, which no screening run used, stopped at
# 2,700 s or 930,000 env steps. Each stage keeps its runs in deploy/results/fast-search/<stage>/
# with its own race.txt. The same command again runs only what is not kept yet (a run cut short
# runs again from zero, deploy/race.sh --results); Ctrl-C stops the search; --status runs nothing
# and lists each candidate's kept and missing seeds per stage. Wall time is the objective, so it refuses to start while
# another erher-learner runs on this machine (the paper grid, say): its time would be shared.
#
# The candidates, fixed on 2026-12-22 before any search run: configs/fetch-push.toml's regime
# (workers_equivalent 8: batch 2,048, 16 episodes and 40 updates per cycle; fp32, 2 lanes), as
# plain HER unless named otherwise, one knob at a time, and the two that cut the most compute
# together:
#   her            the regime as it is (the reference, on fresh seeds)
#   her_u20        train.updates_per_cycle = 20 (half the learning per env step)
#   her_u10        train.updates_per_cycle = 10 (a quarter)
#   her_w4         train.workers_equivalent = 4 (batch 1,024, 8 episodes per cycle: the same
#                  samples per env step in updates twice as frequent and half as large)
#   her_w16        train.workers_equivalent = 16 (batch 4,096, 32 episodes per cycle)
#   her_h128       ddpg.hidden = 128 (~3.5x fewer FLOPs per sample than 256)
#   her_polyak09   ddpg.polyak = 0.9 (targets follow twice as fast as 0.95)
#   her_u20_h128   updates_per_cycle = 20 and hidden = 128
#   her_u20_h128_a2  the same with 2 actors (added later on 2026-12-22, still before any run:
#                  at ~37 MFLOP of learning per env step the learner needs less than the actor's
#                  0.87 ms of MuJoCo per env step, so one actor would leave a core half idle)
#   ranked         the best ranked cell of the paper grid (--ranked SPEC: paper:X or code:X;
#                  default code:0.2, the released code's rule at 0.2), otherwise as `her`
set -euo pipefail
{
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
stage=""; candidates=""; ranked="code:0.2"; commit=(--commit); status=0
while (($#)); do
  case "$1" in
    --stage|--candidates|--ranked)
      [ $# -ge 2 ] && [ -n "$2" ] || { echo "fast-search: $1 needs a value (see --help)" >&2; exit 2; }
      case "$1" in --stage) stage="$2" ;; --candidates) candidates="$2" ;; --ranked) ranked="$2" ;; esac
      shift 2 ;;
    --no-commit) commit=(); shift ;;
    --status) status=1; shift ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    *) echo "fast-search: unknown flag $1 (see --help)" >&2; exit 2 ;;
  esac
done
all=(her her_u20 her_u10 her_w4 her_w16 her_h128 her_polyak09 her_u20_h128 her_u20_h128_a2 ranked)
# The learner flags of a candidate (after race.sh's `--`).
flags() {
  case "$1" in
    her) echo "--threshold none" ;;
    her_u20) echo "--threshold none --set train.updates_per_cycle=20" ;;
    her_u10) echo "--threshold none --set train.updates_per_cycle=10" ;;
    her_w4) echo "--threshold none --workers-equivalent 4" ;;
    her_w16) echo "--threshold none --workers-equivalent 16" ;;
    her_h128) echo "--threshold none --set ddpg.hidden=128" ;;
    her_polyak09) echo "--threshold none --set ddpg.polyak=0.9" ;;
    her_u20_h128|her_u20_h128_a2) echo "--threshold none --set train.updates_per_cycle=20 --set ddpg.hidden=128" ;;
    ranked) echo "--rule $rule_name --threshold $ranked_x" ;;
    *) return 1 ;;
  esac
}
# The actors of a candidate (race.sh --actors): one, but for the two-actor candidate.
actors_of() { case "$1" in *_a2) echo 2 ;; *) echo 1 ;; esac; }
[[ "$ranked" =~ ^(paper|code):([0-9]*\.?[0-9]+)$ ]] \
  || { echo "fast-search: --ranked $ranked: expected paper:X or code:X (e.g. code:0.2)" >&2; exit 2; }
ranked_x=${BASH_REMATCH[2]}; rule_name=paper; [ "${BASH_REMATCH[1]}" = code ] && rule_name=released-code
if ((status)); then
  [ -n "$stage" ] || stage=all
fi
case "$stage" in
  screen|all) ;;
  confirm) [ -n "$candidates" ] || { echo "fast-search: --stage confirm needs --candidates (the best 2-3 of the screen)" >&2; exit 2; } ;;
  "") echo "fast-search: --stage screen or --stage confirm (see --help)" >&2; exit 2 ;;
  *) echo "fast-search: --stage $stage: expected screen or confirm" >&2; exit 2 ;;
esac
# Each stage keeps its runs apart (deploy/results/fast-search/<stage>/, with its own race.txt), so a
# confirmed candidate's median is over the fresh seeds only, not the one it was chosen on.
seeds_of() { case "$1" in screen) echo 100 ;; confirm) echo 200 201 202 ;; esac; }
wall_of() { case "$1" in screen) echo 1800 ;; confirm) echo 2700 ;; esac; }
if [ -n "$candidates" ]; then IFS=',' read -r -a list <<< "$candidates"; else list=("${all[@]}"); fi
for c in "${list[@]}"; do
  flags "$c" >/dev/null || { echo "fast-search: --candidates: unknown candidate $c (${all[*]})" >&2; exit 2; }
done
results_root=deploy/results/fast-search
if ((status)); then
  stages=(screen confirm); [ "$stage" = all ] || stages=("$stage")
  for c in "${list[@]}"; do
    n=$(actors_of "$c"); line="fast-search: $c ($(flags "$c")$( ((n == 1)) || echo "; $n actors")):"
    for st in "${stages[@]}"; do
      kept=(); missing=()
      for s in $(seeds_of "$st"); do
        if [ -f "$results_root/$st/$c-s$s/summary.json" ]; then kept+=("$s"); else missing+=("$s"); fi
      done
      line+=" $st kept ${kept[*]:-none}, not run ${missing[*]:-none};"
    done
    echo "${line%;}"
  done
  exit 0
fi
[ "$stage" != all ] || { echo "fast-search: --stage screen or --stage confirm (all is for --status)" >&2; exit 2; }
if others=$(pgrep -a -f '(^|/)erher-learner (serial|train) ' 2>/dev/null) && [ -n "$others" ]; then
  echo "fast-search: another erher-learner runs here (wall time would be shared with it):" >&2
  echo "$others" >&2
  exit 2
fi
bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
# shellcheck source=cargo-features.sh
source deploy/cargo-features.sh
erher_build release 0 --quiet --release -p erher-learner -p erher-actor --bins
# The search's own copy of the binaries: an edit or a rebuild while it runs changes none of its runs.
bin_dir=runs/fast-search/.bin; mkdir -p "$bin_dir"
for b in erher-learner erher-actor; do
  cp "${CARGO_TARGET_DIR:-$repo/target}/release/$b" "$bin_dir/$b.tmp" && mv "$bin_dir/$b.tmp" "$bin_dir/$b"
done
results="$results_root/$stage"; read -r -a seeds <<< "$(seeds_of "$stage")"; wall=$(wall_of "$stage")
# Ctrl-C or SIGTERM: the race under way stops (and with it its launch) and so does the search.
stopping=0; race_pid=""
trap 'stopping=1; [ -z "$race_pid" ] || kill -TERM "$race_pid" 2>/dev/null || true' INT TERM
for c in "${list[@]}"; do
  read -r -a f <<< "$(flags "$c")"
  for s in "${seeds[@]}"; do
    bash deploy/race.sh --task fetch-push --target 0.9 --seeds 1 --first-seed "$s" --name "$c" --bin "$bin_dir" --actors "$(actors_of "$c")" \
      --max-env-steps 930000 --results "$results" "${commit[@]}" --out "runs/fast-search/$stage/$c-s$s-$(date +%Y%m%d-%H%M%S)" \
      -- "${f[@]}" --wall-secs "$wall" &
    race_pid=$!
    while :; do
      rc=0; wait "$race_pid" || rc=$?
      kill -0 "$race_pid" 2>/dev/null || break
    done
    race_pid=""
    if ((stopping || rc == 130)); then echo "fast-search: stopped by a signal" >&2; exit 130; fi
  done
done
echo "fast-search: every run of the $stage kept so far: $results/race.txt"
exit 0
}
