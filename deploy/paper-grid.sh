#!/usr/bin/env bash
# The paper's experiment (issue 24): ranked HER against plain HER over seeds, both rules, from the
# paper's Table I configs (configs/paper/), one task after another, resumable.
#
#   deploy/paper-grid.sh [--tasks fetch-reach,fetch-push,...] [--no-commit] [--jobs N] [--bin DIR]
#                        [--slots DIR[:K]]
#   deploy/paper-grid.sh --status [--tasks ...]
#
# Runs go to runs/paper-grid/<task>/ (checkpoints, never committed); each finished run's
# config.toml, metrics.csv and summary.json go to deploy/results/paper-grid/<task>/<label>-s<seed>/
# with the task's summary.md, summary.csv and comparison.png, committed to git at once (unless
# --no-commit). Run it again after any interruption: finished runs are kept, unfinished ones resume
# from their newest checkpoint. --status runs nothing: each run of the tasks as done, in progress
# (its newest epoch, last evaluation and the env steps it resumes from) or not started, and the env
# steps left (deploy/experiment.sh --status). --slots DIR[:K] shares the machine with another grid
# given the same DIR (deploy/experiment.sh --slots): start the HandReach pilot and FetchPush as two
# processes with `--slots runs/paper-grid/.slots`, the pilot first: it takes a core, FetchPush the
# other, and FetchPush both once the pilot is done (a grid that waits for a slot gets the next one
# freed, first come, first served).
# The cells and budgets are the issue's, in its order:
#   fetch-reach           20,000 env steps, 5 seeds: HER; paper 0.1 0.2 0.3; code 0.1 0.2 0.3 0.4
#   fetch-push           800,000 env steps: HER, paper 0.2, code 0.2 (5 seeds); paper 0.3,
#                         code 0.4, paper linear 0.35 -> 0.1 over the budget (3 seeds)
#   hand-reach-pilot      HER, seed 0, 2,000,000 env steps: where it plateaus sets the budget below
#   hand-reach            HER, paper 0.05 0.1, code 0.05 (5 seeds), budget HAND_REACH_BUDGET (env),
#                         else deploy/plateau.py's from the committed pilot run (its rule is there)
#   fetch-pick-and-place 2,000,000 env steps, 3 seeds: HER, paper 0.3
#   fetch-push-distributed  item 8's cross-check: FetchPush HER and the best ranked cell, 2 seeds
#                         each, with deploy/launch.sh (1 actor) instead of the serial mode;
#                         the cell is PUSH_BEST_CELL (a cell spec, e.g. code:0.2), else the ranked
#                         cell of highest mean area in the finished FetchPush grid's summary.csv
#                         (a tie: the first in its order)
set -euo pipefail
{
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
tasks="fetch-reach,fetch-push"; commit=(--commit); extra=(); status=0
while (($#)); do
  case "$1" in
    --tasks) [ $# -ge 2 ] || { echo "paper-grid: --tasks needs a value" >&2; exit 2; }; tasks="$2"; shift 2 ;;
    --jobs) [ $# -ge 2 ] || { echo "paper-grid: --jobs needs a value" >&2; exit 2; }; extra+=(--jobs "$2"); shift 2 ;;
    --bin) [ $# -ge 2 ] || { echo "paper-grid: --bin needs a value" >&2; exit 2; }; extra+=(--bin "$2"); shift 2 ;;
    --slots) [ $# -ge 2 ] || { echo "paper-grid: --slots needs a value" >&2; exit 2; }; extra+=(--slots "$2"); shift 2 ;;
    --no-commit) commit=(); shift ;;
    --status) status=1; shift ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    *) echo "paper-grid: unknown flag $1 (see --help)" >&2; exit 2 ;;
  esac
done
# The FetchPush grid's ranked cell of highest mean area, as a cell spec; fails naming why while
# the grid has not finished its 24 runs.
best_push_cell() {
  python3 - deploy/results/paper-grid/fetch-push/summary.csv <<'EOF'
import csv, re, sys
path = sys.argv[1]
try:
    rows = list(csv.DictReader(open(path, newline="")))
    runs = sum(int(r["runs"]) for r in rows)
    ranked = [(float(r["auc_mean"]), r["group"]) for r in rows if r["group"] != "HER"]
except (OSError, KeyError, ValueError) as e:
    sys.exit(f"paper-grid: {path}: {e}")
if runs < 24 or not ranked:
    sys.exit(f"paper-grid: fetch-push-distributed: {path} has {runs} of the grid's 24 runs, so its best "
             "ranked cell is not known yet (or set PUSH_BEST_CELL, e.g. code:0.2)")
group = max(ranked, key=lambda r: r[0])[1]  # the first of equal areas, in the file's order
m = re.fullmatch(r"ER_(paper|code)_([0-9.]+)", group)
if group == "ER_paper_sched":
    print("paper:sched:linear:0.35:0.1")
elif m:
    print(f"{m.group(1)}:{m.group(2)}")
else:
    sys.exit(f"paper-grid: {path}: unknown group {group}")
EOF
}

IFS=',' read -r -a task_list <<< "$tasks"
if [ -n "${PUSH_BEST_CELL:-}" ] && ! [[ "$PUSH_BEST_CELL" =~ ^((paper|code):[0-9]*\.?[0-9]+|paper:sched:(linear|exponential):[0-9]*\.?[0-9]+:[0-9]*\.?[0-9]+)$ ]]; then
  echo "paper-grid: PUSH_BEST_CELL=$PUSH_BEST_CELL: expected one ranked cell spec, paper:X, code:X or paper:sched:KIND:START:END (e.g. code:0.2)" >&2
  exit 2
fi
for t in "${task_list[@]}"; do
  cfg="$t"
  # One update lane per serial run whatever --jobs is: lanes change a run's bits, and the
  # FetchReach cells ran with one (two runs side by side on two cores).
  how=(--mode serial --no-render --lanes 1)
  case "$t" in
    fetch-reach) a=(--budget 20000 --seeds 5 --cells HER,paper:0.1,paper:0.2,paper:0.3,code:0.1,code:0.2,code:0.3,code:0.4) ;;
    fetch-push) a=(--budget 800000 --seeds 5 --cells HER,paper:0.2,code:0.2,paper:0.3@3,code:0.4@3,paper:sched:linear:0.35:0.1@3) ;;
    hand-reach-pilot) cfg=hand-reach; a=(--budget 2000000 --seeds 1 --cells HER) ;;
    hand-reach)
      budget="${HAND_REACH_BUDGET:-}"
      pilot=deploy/results/paper-grid/hand-reach-pilot/HER-s0
      if [ -z "$budget" ] && [ -f "$pilot/summary.json" ]; then
        if ! budget="$(python3 deploy/plateau.py "$pilot" | sed -n 's/^budget=//p')" || [ -z "$budget" ]; then
          echo "paper-grid: hand-reach: deploy/plateau.py $pilot gave no budget (above)" >&2
          if ((status)); then continue; fi
          exit 2
        fi
        echo "paper-grid: hand-reach: budget $budget env steps (deploy/plateau.py $pilot)"
      fi
      if ((status)) && [ -z "$budget" ]; then
        echo "paper-grid: hand-reach: no budget yet (the hand-reach-pilot chooses it); nothing to show"; continue
      fi
      [ -n "$budget" ] || { echo "paper-grid: hand-reach needs the finished hand-reach-pilot (its plateau sets the budget) or HAND_REACH_BUDGET (env steps)" >&2; exit 2; }
      a=(--budget "$budget" --seeds 5 --cells HER,paper:0.05,paper:0.1,code:0.05) ;;
    fetch-pick-and-place) a=(--budget 2000000 --seeds 3 --cells HER,paper:0.3) ;;
    fetch-push-distributed)
      cfg=fetch-push
      best="${PUSH_BEST_CELL:-}"
      if [ -z "$best" ] && ! best="$(best_push_cell 2>&1)"; then
        if ((status)); then echo "$best; nothing to show"; continue; fi
        echo "$best" >&2; exit 2
      fi
      echo "paper-grid: fetch-push-distributed: HER and $best"
      how=(--mode distributed --no-render --actors 1 --jobs 1)
      a=(--budget 800000 --seeds 2 --cells "HER,$best") ;;
    *) echo "paper-grid: unknown task $t (fetch-reach, fetch-push, hand-reach-pilot, hand-reach, fetch-pick-and-place, fetch-push-distributed)" >&2; exit 2 ;;
  esac
  if ((status)); then
    bash deploy/experiment.sh --config "configs/paper/$cfg.toml" "${a[@]}" --out "runs/paper-grid/$t" \
      --results "deploy/results/paper-grid/$t" --status
    continue
  fi
  # The task's own flags last: experiment.sh keeps a flag's last value (--jobs 1 for the
  # distributed cross-check whatever --jobs the serial tasks got).
  bash deploy/experiment.sh --config "configs/paper/$cfg.toml" "${a[@]}" "${extra[@]}" "${how[@]}" \
    --out "runs/paper-grid/$t" --results "deploy/results/paper-grid/$t" "${commit[@]}"
done
exit 0
}
