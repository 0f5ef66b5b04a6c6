#!/usr/bin/env bash
# Bounded soak: the learner with 2 actors while actors are SIGKILLed at random intervals (the
# launcher restarts them), then checks that the learning curve kept rising, the learner's memory
# stayed bounded, policy lag stayed low, and the episode counts add up: received = accepted +
# rejected + duplicates, and per actor process (from the actors' ledgers) produced = taken by an
# earlier learner + received + lost in the outbox + lost in flight + still queued at stop.
#
#   deploy/soak.sh [--minutes M] [--task T] [--debug] [--run-dir DIR]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
minutes=5; task=fetch-reach; debug=(); run_dir=""
while (($#)); do
  case "$1" in
    --minutes) minutes="$2"; shift 2 ;;
    --task) task="$2"; shift 2 ;;
    --debug) debug=(--debug); shift ;;
    --run-dir) run_dir="$2"; shift 2 ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    *) echo "soak: unknown flag $1" >&2; exit 2 ;;
  esac
done
[[ "$minutes" =~ ^[0-9]+([.][0-9]+)?$ ]] || { echo "soak: --minutes must be a number, got $minutes" >&2; exit 2; }
secs=$(python3 -c "print(int(float('$minutes') * 60))")
[ -n "$run_dir" ] || run_dir="runs/soak-$task-$(date +%Y%m%d-%H%M%S)"
log="$run_dir.launch.log"
mkdir -p "$(dirname "$run_dir")"

# The task's config without its `solved` stop: a soak runs for its minutes, not until solved
# (FetchReach's default solves in ~20 s).
# shellcheck source=task-config.sh
source deploy/task-config.sh
config_src=$(task_config "$task") || exit 2
config="$run_dir.config.toml"
grep -v '^[[:space:]]*solved[[:space:]]*=' "$config_src" >"$config"
deploy/launch.sh "${debug[@]}" --config "$config" --actors 2 --wall-secs "$secs" --run-dir "$run_dir" >"$log" 2>&1 &
launch=$!
run_id=""
# Up to an hour: launch.sh builds first, and a build from scratch (a debug soak after a release
# build, a fresh machine) takes tens of minutes on 2 cores; a launcher that dies ends the wait.
for _ in $(seq 1 7200); do
  run_id=$(sed -n 's/^launch: run \([A-Za-z0-9-]*\):.*/\1/p' "$log" | head -n1)
  [ -n "$run_id" ] && break
  kill -0 "$launch" 2>/dev/null || break
  sleep 0.5
done
[ -n "$run_id" ] || { cat "$log" >&2; echo "soak: the launcher did not start the run" >&2; exit 1; }
learner=$(pgrep -f "erher-learner train .*--run-id $run_id" | head -n1)

kills=0; rss_samples=()
end=$((SECONDS + secs - 5))
next_kill=$((SECONDS + 5 + RANDOM % 10))
while kill -0 "$launch" 2>/dev/null && ((SECONDS < end)); do
  if [ -n "$learner" ] && [ -r "/proc/$learner/status" ]; then
    rss_samples+=("$(awk '/VmRSS/ {print $2}' "/proc/$learner/status")")
  fi
  if ((SECONDS >= next_kill)); then
    victim=$(pgrep -f "erher-actor run --run-id $run_id" | shuf -n1 || true)
    if [ -n "$victim" ]; then kill -KILL "$victim" 2>/dev/null && kills=$((kills + 1)); fi
    next_kill=$((SECONDS + 5 + RANDOM % 15))
  fi
  sleep 1
done
rc=0; wait "$launch" || rc=$?
cat "$log"

python3 - "$run_dir" "$kills" "$rc" "${rss_samples[@]}" <<'PY'
import csv, json, sys
run, kills, rc = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
rss = [int(x) for x in sys.argv[4:] if x]
fail = []
rows = list(csv.DictReader(open(f"{run}/metrics.csv")))
t = json.load(open(f"{run}/transport.json"))
succ = [float(r["train_success"]) for r in rows if r["train_success"]]
half = max(1, len(succ) // 2)
early, late = sum(succ[:half]) / half, sum(succ[half:]) / max(1, len(succ) - half)
evals = [float(r["eval_success"]) for r in rows if r["eval_success"]]
late_eval = sum(evals[len(evals) // 2:]) / max(1, len(evals) - len(evals) // 2)
print(f"soak: {len(rows)} metric rows, train success first half {early:.2f}, second half {late:.2f}; "
      f"eval success second half {late_eval:.2f}")
# Learned and kept it through the kills: the training success rose, or the second half's
# evaluations (no exploration noise) succeed. A fast machine solves FetchReach in the first
# epoch, and the noisy training success then only wanders around 0.7-0.9.
if len(succ) < 2 or not (late > early or late_eval >= 0.8):
    fail.append("the learning curve did not rise")
lags = [float(r["policy_lag"]) for r in rows if r.get("policy_lag")]
if lags:
    print(f"soak: policy lag mean {sum(lags) / len(lags):.2f}, max {max(lags):.2f} weights versions")
    # An empirical bound, not a derived one: each actor holds at most its share + lead = 1 + 1
    # episodes of credit per grant, and the lag (in versions, at the learner) stays near 1 when
    # the actors or the learner are the bottleneck. Measured with the kills: mean 0.35 on a quiet
    # Zen 4 and 0.74-1.07 beside the grid, and 2.08 (epochs up to 3.35, rising) in a test lane
    # beside the `distributed` tests. That rise was the version announcing each epoch's
    # evaluation granting a share that never drained while the learner was the bottleneck (found
    # with the in-process test `policy_lag_stays_flat_when_the_actors_outpace_the_learner`;
    # fixed with the weights' credit serial, wire version 3: mean 0.06, max 0.35, flat over 25
    # epochs, beside the grid on the Zen 4). Back to the bound of 2 it had before. A quota that
    # did not hold would let the lag grow with the run.
    if sum(lags) / len(lags) > 2:
        fail.append("actors ran on stale weights (the learner's per-actor episode quota did not hold)")
if rss:
    h = len(rss) // 2
    a, b = max(rss[:max(1, h)]), max(rss[h:] or rss)
    print(f"soak: learner RSS max {a / 1024:.0f} MB (first half), {b / 1024:.0f} MB (second half)")
    if b > a * 1.25 + 50 * 1024:
        fail.append("learner memory kept growing")
accounted = t["accepted"] + t["rejected"] + t["duplicates_dropped"]
print(f"soak: {kills} actors killed; received {t['received']} = accepted {t['accepted']} + rejected "
      f"{t['rejected']} + duplicates {t['duplicates_dropped']}; restarts {t['restarts']}, "
      f"missing in sequence {t['gaps_missing']}")
if accounted != t["received"]:
    fail.append("episode counts do not add up")
# What the actors produced (their ledgers) against what the learner received and lost.
led = t.get("ledger") or {}
incs = led.get("incarnations", [])
parts = ("before", "received", "lost_in_outbox", "lost_in_flight", "unconsumed")
print(f"soak: actors produced {led.get('produced', 0)} episodes in {len(incs)} processes: received "
      f"{led.get('received', 0)}, lost {led.get('lost', 0)} (in outbox {led.get('lost_in_outbox', 0)}, in flight "
      f"{led.get('lost_in_flight', 0)}), still queued at stop {led.get('unconsumed', 0)}")
if not incs:
    fail.append("no ledger report in transport.json")
for c in incs:
    if sum(c[k] for k in parts) != c["produced"]:
        fail.append(f"incarnation {c['incarnation']:x} of actor {c['actor_id']}: episodes unaccounted for")
if led and led["received"] + led["received_without_ledger"] != t["accepted"]:
    fail.append("received episodes do not match the ledgers")
if kills and sum(c["ended"] for c in incs) < min(kills, 1):
    fail.append("no killed actor process shows as ended in the ledger report")
if t["rejected"]:
    fail.append("valid episodes were rejected")
if kills and t["restarts"] + t["incarnations"] < 2 + min(kills, 1):
    fail.append("killed actors did not rejoin")
if rc:
    fail.append(f"launcher exited with {rc}")
if fail:
    print("soak: FAILED: " + "; ".join(fail)); sys.exit(1)
print("soak: passed")
PY
