#!/usr/bin/env bash
# The reproduction grid: every (cell, seed) of a task, resumable, packed onto the machine, then
# the summary table and the comparison plot (the paper's Fig. 3 for one task).
#
#   deploy/experiment.sh --task T --seeds S --cells CELLS [--first-seed K] [--budget ENV_STEPS]
#                        [--config FILE] [--mode serial|distributed] [--jobs N] [--actors N]
#                        [--out DIR] [--results DIR] [--commit] [--checkpoint-minutes M]
#                        [--set KEY=VALUE]... [--no-render] [--debug] [--bin DIR] [--lanes N]
#                        [--slots DIR[:K]] [--status]
#   (--thresholds none,0.1,0.3 [--rule paper|released-code] is the older spelling of --cells)
#
# CELLS is a comma list; each cell is one of (folder label in brackets):
#   HER (or none)                       plain HER                            [HER]
#   paper:X                             the paper's rule, d(g', g) < X      [ER_paper_X]
#   code:X (or released-code:X)         the released code's sample mask     [ER_code_X]
#   paper:sched:KIND:START:END          a decaying threshold (KIND linear or exponential) over the
#                                       budget                               [ER_paper_sched]
# and may end in @N to run only the first N seeds of it (e.g. paper:0.3@3). Thresholds are
# distances (the paper's -0.3 is 0.3). Runs go to DIR/<label>-s<seed>/ with console output in
# DIR/<label>-s<seed>.out; seeds are the outer loop, so the cells of a seed finish together.
#
# Run it again and it continues: a finished run (summary.json with a budget stop) is kept, an
# unfinished one is resumed from its newest checkpoint (the grid checkpoints with the replay
# buffer every M minutes, default 3, at an epoch's end, so a kill loses at most that much), and
# only a run that never checkpointed starts again (its folder is moved to DIR/.aside/).
# --jobs N runs N runs at once (serial mode: default 2 on 2+ cores, each with
# max(1, cores / N) update lanes, or --lanes N; distributed mode: 1). --results DIR copies each finished run's
# config.toml, metrics.csv and summary.json to DIR/<label>-s<seed>/ and keeps DIR/summary.md,
# summary.csv and comparison.png up to date; --commit also commits DIR to git after each run.
# --mode serial (default) uses `erher-learner serial`, a pure function of (config, seed, CPU
# kind); distributed uses deploy/launch.sh. Default DIR: runs/grid-<task>-<time>. --bin DIR takes
# erher-learner and erher-actor from DIR instead of building them. Either way every run of the
# grid, serial or through deploy/launch.sh (its --bin), runs the grid's own copy in the --out
# folder's .bin/, so a rebuild or an edit while it runs changes none of its runs, resumed ones
# included.
# --slots DIR[:K] shares the machine with other grids given the same DIR: a run starts only once
# it holds its slots (of K lock files in DIR, default K = the CPU count; a serial run takes one
# per update lane, a distributed one all K, for its learner's lanes and its actors) and keeps them
# until its last process ends, so grids started side by side (FetchPush and the HandReach pilot,
# say) never run more than K slots' worth at once. First come, first served: a grid waiting for
# slots registers in DIR, and another grid does not start a run while an earlier waiter (a live
# process, the same one: its boot id and start time are in the file) is still waiting, so the
# waiter gets the next slot freed, within its poll (20 s, or ERHER_SLOT_POLL_SECS).
# --status (with --out DIR) runs, builds and writes nothing: it prints each run of the grid as done
# (its final eval; from DIR or --results), in progress (its newest epoch and last evaluation, and
# the env steps its newest checkpoint resumes from) or not started, then the env steps left and
# the time they take, one run at a time, at the pace of the runs in progress' newest epochs.
# Exits 2 on bad flags, 1 if any run failed (after summarizing the runs that finished).
set -euo pipefail
# The whole script is one brace group, read before it runs: editing this file while a grid runs
# (for hours) cannot change the running grid.
{
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

die() { echo "experiment: $*" >&2; exit 2; }
say() { echo "experiment: $*" >&2; }
task=""; seeds=""; first_seed=0; cells=""; thresholds=""; rule=paper; budget=""; mode=serial
actors=""; out=""; results=""; commit=0; jobs=""; ckpt_minutes=3; config=""; render=1
profile=release; sets=(); prebuilt=""; lanes=""; status=0; slots=""
while (($#)); do
  case "$1" in
    --task|--seeds|--first-seed|--cells|--thresholds|--rule|--budget|--mode|--actors|--out|--results|--jobs|--checkpoint-minutes|--config|--set|--bin|--lanes|--slots)
      [ $# -ge 2 ] && [ -n "$2" ] || die "$1 needs a value"
      case "$1" in
        --task) task="$2" ;; --seeds) seeds="$2" ;; --first-seed) first_seed="$2" ;;
        --cells) cells="$2" ;; --thresholds) thresholds="$2" ;; --rule) rule="$2" ;;
        --budget) budget="$2" ;; --mode) mode="$2" ;; --actors) actors="$2" ;; --out) out="$2" ;;
        --results) results="$2" ;; --jobs) jobs="$2" ;; --checkpoint-minutes) ckpt_minutes="$2" ;;
        --config) config="$2" ;; --set) sets+=(--set "$2") ;; --bin) prebuilt="$2" ;; --lanes) lanes="$2" ;;
        --slots) slots="$2" ;;
      esac
      shift 2 ;;
    --commit) commit=1; shift ;;
    --status) status=1; shift ;;
    --no-render) render=0; shift ;;
    --debug) profile=debug; shift ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    *) die "unknown flag $1 (see --help)" ;;
  esac
done

# Counts are decimal (a leading zero would be octal to bash arithmetic).
count() { [[ "$2" =~ ^[0-9]{1,9}$ ]] || die "$1 must be a whole number, got $2"; echo $((10#$2)); }
[ -n "$config" ] || [ -n "$task" ] || die "--task is required (e.g. --task fetch-reach)"
if [ -n "$config" ]; then
  [ -f "$config" ] || die "--config $config: no such file"
  ftask=$(sed -n 's/^task *= *"\([a-z-]*\)".*/\1/p' "$config" | head -n1)
  [ -n "$ftask" ] || die "--config $config: no task = \"...\" line"
  if [ -n "$task" ]; then
    # shellcheck source=task-config.sh
    source deploy/task-config.sh
    t=$(basename "$(task_config "$task")" .toml) || exit 2
    [ "$t" = "$ftask" ] || die "--task $task contradicts --config $config, which trains $ftask"
  fi
  task=$ftask
else
  # shellcheck source=task-config.sh
  source deploy/task-config.sh
  config=$(task_config "$task") || exit 2
  task=$(basename "$config" .toml)
fi
[ -n "$seeds" ] || die "--seeds is required (the number of seeds, e.g. --seeds 5)"
seeds=$(count --seeds "$seeds"); ((seeds >= 1 && seeds <= 100)) || die "--seeds must be a count 1..100, got $seeds"
first_seed=$(count --first-seed "$first_seed")
case "$mode" in serial|distributed) ;; *) die "--mode must be serial or distributed, got $mode" ;; esac
if [ -n "$budget" ]; then
  budget=$(count --budget "$budget"); ((budget >= 1)) || die "--budget must be a positive number of env steps, got $budget"
fi
if [ -n "$actors" ]; then
  actors=$(count --actors "$actors"); ((actors >= 1 && actors <= 16)) || die "--actors must be 1..16, got $actors"
  [ "$mode" = distributed ] || say "note: --actors is ignored in --mode serial"
fi
cores=$(nproc)
if [ -z "$jobs" ]; then
  if [ "$mode" = serial ] && ((cores >= 2)); then jobs=2; else jobs=1; fi
fi
jobs=$(count --jobs "$jobs"); ((jobs >= 1 && jobs <= 64)) || die "--jobs must be 1..64, got $jobs"
[[ "$ckpt_minutes" =~ ^[0-9]*\.?[0-9]+$ ]] && awk -v m="$ckpt_minutes" 'BEGIN { exit !(m >= 0.01) }' \
  || die "--checkpoint-minutes must be a number of minutes >= 0.01, got $ckpt_minutes"
threads=$(( cores / jobs )); ((threads >= 1)) || threads=1
# Update lanes change the order of the gradient sums, hence the bits of a run: a grid pins them
# (and a resumed run keeps them) so every cell of it is the same function of (config, seed).
if [ -n "$lanes" ]; then
  threads=$(count --lanes "$lanes"); ((threads >= 1 && threads <= 64)) || die "--lanes must be 1..64, got $lanes"
fi

# The shared slots: DIR/slot-0 .. slot-(K-1), lock files a run holds for as long as it runs.
slot_dir=""; slot_count=0; per_run=1
if [ -n "$slots" ]; then
  slot_dir=${slots%:*}; slot_count=$cores
  [ "$slot_dir" = "$slots" ] || slot_count=$(count "--slots $slots: K" "${slots##*:}")
  [ -n "$slot_dir" ] || die "--slots $slots: expected DIR or DIR:K"
  ((slot_count >= 1 && slot_count <= 256)) || die "--slots $slots: K must be 1..256"
  if [ "$mode" = serial ]; then per_run=$threads; else per_run=$slot_count; fi
  ((per_run <= slot_count)) || per_run=$slot_count
  mkdir -p "$slot_dir" 2>/dev/null && touch "$slot_dir/slot-0" 2>/dev/null \
    || die "--slots $slots: cannot make the slot files in $slot_dir"
fi
poll=${ERHER_SLOT_POLL_SECS:-20}
[[ "$poll" =~ ^[0-9]+(\.[0-9]+)?$ ]] && awk -v p="$poll" 'BEGIN { exit !(p > 0) }' \
  || die "ERHER_SLOT_POLL_SECS must be a positive number of seconds, got $poll"

if [ -n "$thresholds" ]; then
  [ -z "$cells" ] || die "give --cells or --thresholds, not both"
  case "$rule" in paper|released-code) ;; *) die "--rule must be paper or released-code, got $rule" ;; esac
  IFS=',' read -r -a tl <<< "$thresholds"
  for t in "${tl[@]}"; do
    if [ "$t" = none ]; then cells+="${cells:+,}HER"; else cells+="${cells:+,}$rule:$t"; fi
  done
fi
[ -n "$cells" ] || die "--cells is required (e.g. --cells HER,paper:0.2,code:0.2)"

# Parse the cells: label, the learner flags of the cell, and how many seeds it runs.
is_dist() { [[ "$1" =~ ^[0-9]*\.?[0-9]+$ ]] && awk -v t="$1" 'BEGIN { exit !(t > 0) }'; }
labels=(); declare -A cell_args=() cell_seeds=()
IFS=',' read -r -a cell_list <<< "$cells"
((${#cell_list[@]})) || die "--cells is empty"
for c in "${cell_list[@]}"; do
  n=$seeds
  if [[ "$c" == *@* ]]; then
    n=$(count "--cells $c (after @)" "${c##*@}"); c=${c%@*}
    ((n >= 1 && n <= seeds)) || die "--cells: $c@$n must run 1..$seeds seeds"
  fi
  case "$c" in
    HER|none) label=HER; a=(--threshold none) ;;
    paper:sched:*|code:sched:*|released-code:sched:*)
      r=${c%%:*}; [ "$r" = paper ] || r=released-code
      IFS=: read -r _ _ kind start end extra <<< "$c"
      [ -z "${extra:-}" ] || die "--cells: \`$c\`: expected RULE:sched:KIND:START:END"
      case "$kind" in linear|exponential) ;; *) die "--cells: \`$c\`: KIND must be linear or exponential" ;; esac
      is_dist "$start" && is_dist "$end" || die "--cells: \`$c\`: START and END must be positive distances"
      label=ER_${r/released-/}_sched
      a=(--rule "$r" --set "her.schedule.kind=$kind" --set "her.schedule.start=$start" --set "her.schedule.end=$end"
         --set "her.schedule.env_steps=${budget:-SCHEDULE_BUDGET}")
      ;;
    paper:*|code:*|released-code:*)
      r=${c%%:*}; x=${c#*:}; [ "$r" = paper ] || r=released-code
      is_dist "$x" || die "--cells: \`$c\`: \`$x\` is not a positive distance (the paper's -0.3 is 0.3)"
      label=ER_${r/released-/}_$x; a=(--rule "$r" --threshold "$x") ;;
    *) die "--cells: \`$c\` is not HER, paper:X, code:X or paper:sched:KIND:START:END" ;;
  esac
  [ -z "${cell_args[$label]:-}" ] || die "--cells: $label is listed twice"
  if [[ "${a[*]}" == *SCHEDULE_BUDGET* ]]; then
    # Without --budget the schedule spans the config's env-steps budget.
    b=$(sed -n 's/^env_steps *= *\([0-9_]*\).*/\1/p' "$config" | tr -d _ | tail -n1)
    [ -n "$b" ] || die "--cells: $c needs --budget (the config has no budget.env_steps)"
    a=("${a[@]/SCHEDULE_BUDGET/$b}")
  fi
  labels+=("$label"); cell_args[$label]="${a[*]}"; cell_seeds[$label]=$n
done
status_out=$out
[ -n "$out" ] || out="runs/grid-$task-$(date +%Y%m%d-%H%M%S)"
[[ "$out" != *,* && "$out" != *=* ]] || die "--out must not contain a comma or =: $out"
[[ -z "$results" || ( "$results" != *,* && "$results" != *=* ) ]] || die "--results must not contain a comma or =: $results"
if ((commit)); then
  [ -n "$results" ] || die "--commit needs --results DIR (what to commit)"
  git rev-parse --git-dir >/dev/null 2>&1 || die "--commit: $repo is not a git checkout"
fi

# A run is done when its summary says it stopped at a budget (not a signal or a wall cap).
finished() {
  [ -f "$1/summary.json" ] && grep -Eq '"stop_reason": *"(env-steps-budget|episodes-budget|target-success|solved)"' "$1/summary.json"
}
has_checkpoint() { compgen -G "$1/checkpoint/ckpt-*.erher" >/dev/null; }
json_num() { sed -n "s/.*\"$2\": *\([0-9.eE+-]*\).*/\1/p" "$1" | head -n1; }

# --status: where each run of the grid stands, from its files alone.
if ((status)); then
  [ -n "$status_out" ] || die "--status needs --out DIR (the grid's runs folder)"
  b=${budget:-$(sed -n 's/^env_steps *= *\([0-9_]*\).*/\1/p' "$config" | tr -d _ | tail -n1)}
  n_done=0; n_prog=0; n_new=0; left=0; total=0; pace_steps=""; pace_secs=""
  echo "experiment: $task, runs in $out${results:+, results in $results}, budget ${b:-unknown} env steps per run"
  for ((s = first_seed; s < first_seed + seeds; s++)); do
    for l in "${labels[@]}"; do
      ((s < first_seed + ${cell_seeds[$l]})) || continue
      total=$((total + 1)); name="$l-s$s"; d=""
      if finished "$out/$name"; then d="$out/$name"; elif [ -n "$results" ] && finished "$results/$name"; then d="$results/$name"; fi
      if [ -n "$d" ]; then
        n_done=$((n_done + 1))
        printf '  %-22s done         %s env steps, final eval %s (%s)\n' "$name" \
          "$(json_num "$d/summary.json" env_steps)" "$(json_num "$d/summary.json" final_eval_success)" "$d"
      elif [ -d "$out/$name" ]; then
        n_prog=$((n_prog + 1))
        ck=$(compgen -G "$out/$name/checkpoint/ckpt-*.erher" | sed 's/.*ckpt-0*\([0-9][0-9]*\)\.erher$/\1/' | sort -n | tail -n1 || true)
        # The newest row, and the env steps of the row whose updates match the newest checkpoint.
        # Also the newest epoch's pace: its env steps and wall seconds since the row before.
        read -r epoch steps ev from ds dw < <(awk -F, -v ck="${ck:-none}" '
          NR == 1 { for (i = 1; i <= NF; i++) c[$i] = i; next }
          { ds = $c["env_steps"] - st; dw = $c["wall_secs"] - w; w = $c["wall_secs"]
            e = $c["epoch"]; st = $c["env_steps"]; if ($c["eval_success"] != "") v = $c["eval_success"]
            if ($c["updates"] == ck) r = st }
          END { if (NR < 3 || dw <= 0) { ds = 0; dw = 0 }
                print (e == "" ? "none" : e), st + 0, (v == "" ? "none" : v), (r == "" ? "none" : r), ds, dw }' \
          "$out/$name/metrics.csv" 2>/dev/null || echo none 0 none none 0 0)
        pace=""
        if [ "$dw" != 0 ]; then
          pace=" ($ds in the last epoch's $(printf '%.0f' "$dw") s)"; pace_steps+=" $ds"; pace_secs+=" $dw"
        fi
        if [ "$from" != none ]; then resume="$from env steps"
        elif [ -n "$ck" ]; then resume="a checkpoint newer than its rows"; from=0
        else resume="nothing (no checkpoint: it starts again)"; from=0; fi
        if [ "$epoch" = none ]; then
          printf '  %-22s in progress  no epoch finished yet; resumes from %s\n' "$name" "$resume"
        else
          printf '  %-22s in progress  epoch %s, %s env steps%s, last eval %s; resumes from %s\n' "$name" "$epoch" "$steps" "$pace" "$ev" "$resume"
        fi
        [ -z "$b" ] || left=$((left + b - from))
      else
        n_new=$((n_new + 1))
        printf '  %-22s not started\n' "$name"
        [ -z "$b" ] || left=$((left + b))
      fi
    done
  done
  # The time left at the pace of the runs in progress (each run's own; runs side by side share it).
  eta=""
  if [ -n "$b" ] && [ -n "$pace_steps" ] && ((left > 0)); then
    eta=$(awk -v s="$pace_steps" -v w="$pace_secs" -v left="$left" 'BEGIN {
      n = split(s, a, " "); split(w, b, " "); for (i = 1; i <= n; i++) { ts += a[i]; tw += b[i] }
      r = ts / tw; t = left / r
      printf ", ~%s of one run at a time at the last epochs\x27 %.0f env steps/s per run", (t < 3600 ? sprintf("%d min", int(t / 60 + 0.999)) : sprintf("%.1f h", t / 3600)), r }')
  fi
  echo "experiment: $total $( ((total == 1)) && echo run || echo runs): $n_done done, $n_prog in progress, $n_new not started${b:+; $left env steps left}$eta"
  exit 0
fi

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
if [ -n "$prebuilt" ]; then
  [ -x "$prebuilt/erher-learner" ] && [ -x "$prebuilt/erher-actor" ] || die "--bin $prebuilt: no erher-learner and erher-actor there"
  from=$prebuilt
else
  cargo_flags=(--quiet); [ "$profile" = release ] && cargo_flags+=(--release)
  # shellcheck source=cargo-features.sh
  source deploy/cargo-features.sh
  erher_build "$profile" 0 "${cargo_flags[@]}" -p erher-learner -p erher-actor --bins
  from="${CARGO_TARGET_DIR:-$repo/target}/$profile"
fi
mkdir -p "$out/.bin"
# The grid runs its own copy of the binaries: a rebuild while it runs changes no run of it.
for b in erher-learner erher-actor; do
  cp "$from/$b" "$out/.bin/$b.tmp" && mv "$out/.bin/$b.tmp" "$out/.bin/$b"
done
bin="$(cd "$out/.bin" && pwd)"

# Copies a finished run's results and refreshes (and with --commit, commits) the task summary.
publish() {
  local name=$1 dir=$2
  [ -n "$results" ] || return 0
  mkdir -p "$results/$name"
  cp "$dir/config.toml" "$dir/metrics.csv" "$dir/summary.json" "$results/$name/"
  summarize_into "$results" "$results" || say "summarizing $results failed (the run's files are kept)"
  ((commit)) || return 0
  local i
  for i in 1 2 3 4 5 6 7 8 9 10; do
    if git add -- "$results" && git commit -q -m "grid: $task $name ($(json_num "$dir/summary.json" env_steps) env steps, final eval $(json_num "$dir/summary.json" final_eval_success))" -- "$results" >/dev/null 2>&1; then
      say "committed $results/$name"; return 0
    fi
    git diff --cached --quiet -- "$results" && git diff --quiet -- "$results" && return 0  # nothing new
    sleep 3  # another git command holds the index
  done
  say "could not commit $results/$name (the files are in place; commit them by hand)"
}

# summary.md, summary.csv and comparison.png of every finished run under $1, written into $2.
summarize_into() {
  local from=$1 to=$2 l s d args=()
  for l in "${labels[@]}"; do
    local dirs=""
    for ((s = first_seed; s < first_seed + ${cell_seeds[$l]}; s++)); do
      d="$from/$l-s$s"
      [ -f "$d/summary.json" ] && [ -f "$d/metrics.csv" ] && finished "$d" && dirs+="${dirs:+,}$d"
    done
    [ -n "$dirs" ] && args+=(--label "$l=$dirs")
  done
  ((${#args[@]})) || return 0
  # Each ranked cell against plain HER, when the grid has it.
  [[ " ${args[*]} " == *" HER="* ]] && args+=(--baseline HER)
  "$bin/erher-learner" summarize --out "$to" "${args[@]}" >/dev/null
}

declare -A running=()   # pid -> run name
stopping=0
on_signal() {
  stopping=1
  say "stopping (signal): the running runs write a final checkpoint; run the same command to continue"
  for p in "${!running[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
}
trap on_signal INT TERM

# One run, in the background: fresh, or resumed from its newest checkpoint.
start_run() {
  local label=$1 s=$2 name="$1-s$2" dir="$out/$1-s$2" log="$out/$1-s$2.out"
  local -a a
  read -r -a a <<< "${cell_args[$label]}"
  local ck=(--set checkpoint.include_replay=true --set "checkpoint.every_minutes=$ckpt_minutes")
  local bud=(); [ -n "$budget" ] && bud=(--env-steps "$budget")
  if [ -e "$dir" ] && ! has_checkpoint "$dir"; then
    mkdir -p "$out/.aside"
    say "$name: no checkpoint to resume from; moved to $out/.aside/ and started again"
    mv "$dir" "$out/.aside/$name-$(date +%s)"
  fi
  if [ "$mode" = serial ]; then
    if [ -e "$dir" ]; then
      say "$name: resuming from its newest checkpoint"
      "$bin/erher-learner" serial --resume "$dir" --progress never --threads "$threads" "${bud[@]}" "${ck[@]}" >>"$log" 2>&1 &
    else
      say "$name: starting (serial, $threads lane(s))"
      "$bin/erher-learner" serial --config "$config" --run-dir "$dir" --seed "$s" --progress never \
        --threads "$threads" "${a[@]}" "${sets[@]}" "${bud[@]}" "${ck[@]}" >"$log" 2>&1 &
    fi
  else
    local la=(--no-render --bin "$bin" "${bud[@]}" "${ck[@]}")
    [ -n "$actors" ] && la+=(--actors "$actors")
    [ "$profile" = debug ] && la+=(--debug)
    if [ -e "$dir" ]; then
      say "$name: resuming from its newest checkpoint (distributed)"
      bash deploy/launch.sh --resume "$dir" "${la[@]}" >>"$log" 2>&1 &
    else
      say "$name: starting (distributed)"
      bash deploy/launch.sh --config "$config" --run-dir "$dir" --seed "$s" "${a[@]}" "${sets[@]}" "${la[@]}" >"$log" 2>&1 &
    fi
  fi
  running[$!]=$name
}

# The queue, seed-major: every cell's seed K before any cell's seed K+1.
queue=(); total=0; failed=0; done_now=0
for ((s = first_seed; s < first_seed + seeds; s++)); do
  for l in "${labels[@]}"; do
    ((s < first_seed + ${cell_seeds[$l]})) || continue
    total=$((total + 1))
    if finished "$out/$l-s$s"; then
      if [ -n "$results" ] && [ ! -f "$results/$l-s$s/summary.json" ]; then publish "$l-s$s" "$out/$l-s$s"; fi
      continue
    fi
    # Kept in --results but not under --out (the machine was replaced, or runs/ cleaned): done.
    if [ -n "$results" ] && finished "$results/$l-s$s"; then continue; fi
    queue+=("$l $s")
  done
done
say "$task: $total $( ((total == 1)) && echo run || echo runs), $((total - ${#queue[@]})) already done, ${#queue[@]} to run, $jobs at a time (config $config)${slot_dir:+; sharing the slots in $slot_dir (slots: $slot_count, per run: $per_run)}"

# With --slots: takes per_run free slots (each a lock on its own descriptor, which the run's
# processes inherit, so the lock lasts until the last of them ends), or none at all. A grid that
# finds none registers as a waiter (DIR/wait-<pid>, its mtime the time it started waiting); a
# grid yields to any earlier waiter that is still alive. A waiter file holds its process's boot
# id and start time (/proc/PID/stat's field 22), so a grid killed without cleaning up (SIGKILL, a
# reboot) leaves a file that counts as gone even when its PID now belongs to another process.
held=(); waiter=""
# A process's identity beyond its PID: the boot id and its start time in clock ticks since boot.
proc_stamp() {
  local stat boot
  stat=$(cat "/proc/$1/stat" 2>/dev/null) && boot=$(cat /proc/sys/kernel/random/boot_id 2>/dev/null) || return 1
  stat=${stat##*) }   # the fields after the command name (which may hold spaces and parentheses)
  # shellcheck disable=SC2086
  set -- $stat        # now $1 is field 3 (the state), so field 22 is $20
  echo "$boot ${20}"
}
waiter_alive() {
  local want have
  want=$(cat "$1" 2>/dev/null) && have=$(proc_stamp "${1##*/wait-}") && [ "$want" = "$have" ]
}
take_slots() {
  held=()
  ((slot_count)) || return 0
  local i fd w mine=""
  [ -n "$waiter" ] && mine=$waiter
  for w in "$slot_dir"/wait-*; do
    [ -e "$w" ] && [ "$w" != "$mine" ] || continue
    if ! waiter_alive "$w"; then rm -f "$w"; continue; fi   # its grid is gone
    if [ -z "$mine" ] || [ "$w" -ot "$mine" ]; then wait_for_slot; return 1; fi
  done
  for ((i = 0; i < slot_count && ${#held[@]} < per_run; i++)); do
    exec {fd}>>"$slot_dir/slot-$i"
    if flock -n "$fd"; then held+=("$fd"); else exec {fd}>&-; fi
  done
  if ((${#held[@]} == per_run)); then
    [ -z "$waiter" ] || rm -f "$waiter"
    waiter=""; return 0
  fi
  drop_slots; wait_for_slot; return 1
}
wait_for_slot() {
  [ -n "$waiter" ] && return 0
  # Written whole under a name the others skip, then renamed: no grid reads it half-written.
  proc_stamp $$ > "$slot_dir/.wait-$$" && mv -f "$slot_dir/.wait-$$" "$slot_dir/wait-$$" \
    || die "--slots: cannot register as a waiter in $slot_dir"
  waiter="$slot_dir/wait-$$"
}
# The grid's own copies of the slot descriptors: closed once the run holds them (or on failure).
drop_slots() { local fd; for fd in "${held[@]}"; do exec {fd}>&-; done; held=(); }
said_waiting=0
trap '[ -z "$waiter" ] || rm -f "$waiter"' EXIT

next=0
while ((stopping == 0)) && { ((next < ${#queue[@]})) || ((${#running[@]})); }; do
  short=0
  while ((stopping == 0 && next < ${#queue[@]} && ${#running[@]} < jobs)); do
    if ! take_slots; then short=1; break; fi
    # A signal that came while it took the slots: start nothing more.
    if ((stopping)); then drop_slots; break; fi
    read -r l s <<< "${queue[$next]}"; next=$((next + 1))
    start_run "$l" "$s"
    drop_slots; said_waiting=0
  done
  pid=""; rc=0; timer=""
  # Waiting for a slot: wake up every poll seconds to try again, or when a run of this grid ends.
  if ((short)); then
    ((said_waiting)) || say "waiting for a free slot in $slot_dir (slots: $slot_count, per run: $per_run)"
    said_waiting=1
    sleep "$poll" & timer=$!
  fi
  wait -n -p pid "${!running[@]}" $timer || rc=$?
  if [ -n "$timer" ]; then kill "$timer" 2>/dev/null || true; wait "$timer" 2>/dev/null || true; fi
  [ -n "${pid:-}" ] || continue   # a signal interrupted the wait (wait -p leaves pid unset)
  [ "$pid" != "$timer" ] || continue
  name=${running[$pid]}; unset "running[$pid]"
  if finished "$out/$name"; then
    done_now=$((done_now + 1))
    final=$(json_num "$out/$name/summary.json" final_eval_success)
    say "$name: done, final eval success $final ($((total - ${#queue[@]} + done_now))/$total)"
    publish "$name" "$out/$name"
  elif ((stopping)); then
    say "$name: stopped; its newest checkpoint is kept for the next run of this command"
  else
    failed=$((failed + 1))
    say "$name: FAILED (exit $rc); last lines of $out/$name.out:"
    tail -n 5 "$out/$name.out" | sed 's/^/    /' >&2
  fi
done
if ((stopping)); then
  for p in "${!running[@]}"; do
    wait "$p" 2>/dev/null || true
    say "${running[$p]}: stopped; its newest checkpoint is kept for the next run of this command"
  done
  exit 130
fi

summarize_into "$out" "$out" || { say "summarize failed"; exit 1; }
if [ -f "$out/summary.md" ]; then
  say "table: $out/summary.md"
  say "plot:  $out/comparison.png"
  echo "experiment: table: $out/summary.md"
  echo "experiment: plot:  $out/comparison.png"
fi
# The best run of each cell (highest final eval success, the first on ties) as an animated GIF.
if ((render)); then
  for l in "${labels[@]}"; do
    best=""; best_final=-1
    for ((s = first_seed; s < first_seed + ${cell_seeds[$l]}; s++)); do
      d="$out/$l-s$s"; finished "$d" || continue
      f=$(json_num "$d/summary.json" final_eval_success)
      [ -n "$f" ] || continue
      if awk -v a="$f" -v b="$best_final" 'BEGIN { exit !(a > b) }'; then best=$d; best_final=$f; fi
    done
    [ -n "$best" ] && [ -f "$best/policy/policy.json" ] || continue
    gif="$out/$l-best.gif"
    if "$bin/erher-actor" render --checkpoint "$best" --episodes 3 --out "$gif" >/dev/null 2>"$gif.log"; then
      echo "experiment: best run of $l ($best, final $best_final): $gif"
      rm -f "$gif.log"
    else
      say "rendering $best failed (see $gif.log)"
    fi
  done
fi
if ((failed)); then
  say "$failed of $total runs failed (see the .out files in $out)"
  exit 1
fi
exit 0
}
