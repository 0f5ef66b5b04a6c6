#!/usr/bin/env bash
# Is a serial run a pure function of (config, seed, CPU kind)? Runs the same serial cell twice,
# side by side (one update lane each, as the grid packs them), and compares their metrics.csv
# byte for byte without the time columns (wall_secs, episodes_per_sec, updates_per_sec).
# Prints each run's wall time and env steps per second (the paired throughput the grid gets).
#
#   deploy/repro-check.sh [--config FILE] [--env-steps N] [--out DIR] [-- LEARNER FLAGS...]
#
# Defaults: configs/paper/fetch-push.toml, 80000 env steps, plain HER (--threshold none),
# seed 0, DIR runs/repro-<time>. Exits 0 when the two agree, 1 when they differ (the first
# differing line is printed), 2 on bad flags.
set -euo pipefail
{
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
config=configs/paper/fetch-push.toml; steps=80000; out=""; extra=()
while (($#)); do
  case "$1" in
    --config) config="$2"; shift 2 ;;
    --env-steps) steps="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    *) echo "repro-check: unknown flag $1 (see --help)" >&2; exit 2 ;;
  esac
done
[ -f "$config" ] || { echo "repro-check: --config $config: no such file" >&2; exit 2; }
[[ "$steps" =~ ^[1-9][0-9]{0,9}$ ]] || { echo "repro-check: --env-steps must be a positive whole number, got $steps" >&2; exit 2; }
((${#extra[@]})) || extra=(--threshold none --seed 0)
[ -n "$out" ] || out="runs/repro-$(date +%Y%m%d-%H%M%S)"
[ ! -e "$out/a" ] && [ ! -e "$out/b" ] || { echo "repro-check: $out already holds runs a/ and b/" >&2; exit 2; }

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
# shellcheck source=cargo-features.sh
source deploy/cargo-features.sh
erher_build release 0 --quiet --release -p erher-learner -p erher-actor --bins
bin="${CARGO_TARGET_DIR:-$repo/target}/release/erher-learner"
mkdir -p "$out"
declare -A pids=() t0=()
for r in a b; do
  t0[$r]=$(date +%s.%N)
  "$bin" serial --config "$config" --run-dir "$out/$r" --env-steps "$steps" --threads 1 --progress never \
    "${extra[@]}" >"$out/$r.out" 2>&1 &
  pids[$r]=$!
done
trap 'kill -TERM "${pids[@]}" 2>/dev/null || true' INT TERM
for r in a b; do
  wait "${pids[$r]}" || { echo "repro-check: run $r failed; see $out/$r.out" >&2; tail -n 5 "$out/$r.out" >&2; exit 1; }
  secs=$(awk -v a="${t0[$r]}" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
  got=$(sed -n 's/.*"env_steps": *\([0-9]*\).*/\1/p' "$out/$r/summary.json" | head -n1)
  echo "repro-check: run $r: $got env steps in $secs s ($(awk -v n="$got" -v s="$secs" 'BEGIN { printf "%.0f", n / s }') env steps/s), side by side with the other"
done
# Drop the time columns, by name.
strip() {
  awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) drop[i] = ($i == "wall_secs" || $i == "episodes_per_sec" || $i == "updates_per_sec") }
           { line = ""; for (i = 1; i <= NF; i++) if (!drop[i]) line = line (line == "" ? "" : ",") $i; print line }' "$1"
}
strip "$out/a/metrics.csv" >"$out/a.metrics-untimed.csv"
strip "$out/b/metrics.csv" >"$out/b.metrics-untimed.csv"
rows=$(($(wc -l <"$out/a.metrics-untimed.csv") - 1))
if cmp -s "$out/a.metrics-untimed.csv" "$out/b.metrics-untimed.csv"; then
  echo "repro-check: identical: $rows metrics rows of $config (${extra[*]}) agree byte for byte outside the time columns"
  echo "repro-check: CPU: $(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -n1)"
  exit 0
fi
echo "repro-check: DIFFERENT: the first differing line:" >&2
diff "$out/a.metrics-untimed.csv" "$out/b.metrics-untimed.csv" | head -n 4 >&2
exit 1
}
