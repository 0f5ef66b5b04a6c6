#!/usr/bin/env bash
# Builds the workspace's test binaries (release) and runs them in parallel lanes, slowest first;
# called by deploy/test.sh after its build checks. `cargo test` runs its binaries one after
# another, and most of ours wait on processes, sockets and backoffs more than they compute (the
# serial run: 826 s of wall time for 1051 s of CPU on 2 cores), so two lanes finish in about the
# CPU time over the cores. cargo-nextest schedules this way too, but it is not in the package
# registries' prebuilt form here and building it from source costs more minutes than it saves.
#
#   deploy/test-lanes.sh [CARGO TEST ARGS] [-- TEST BINARY ARGS]
#
# CARGO TEST ARGS select what is built and run (`-p erher-learner`, `--test distributed`);
# TEST BINARY ARGS go to every test binary (a name filter, `--nocapture`, `--test-threads 1`).
# ERHER_TEST_LANES sets the number of lanes (default: the CPU count, at most 4). Each binary's
# output is printed whole when it finishes; the exit status is 1 when any binary failed.
set -euo pipefail
case "${1:-}" in -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;; esac
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

cargo_args=()
bin_args=()
while (($#)); do
  if [ "$1" = "--" ]; then shift; bin_args=("$@"); break; fi
  cargo_args+=("$1"); shift
done
lanes="${ERHER_TEST_LANES:-$(nproc)}"
[ "${ERHER_TEST_LANES:-}" ] || { [ "$lanes" -le 4 ] || lanes=4; }
case " ${cargo_args[*]} " in
  *" -p "* | *" --package "* | *" --package="*) ;;
  *) cargo_args=(--workspace "${cargo_args[@]}") ;;
esac
[[ "$lanes" =~ ^[1-9][0-9]*$ ]] || { echo "test: ERHER_TEST_LANES must be a positive integer, got '$lanes'" >&2; exit 2; }

# Build (cargo's progress and errors on stderr) and list what was built (its JSON on stdout).
list="$(cargo test --release --all-features --no-run --message-format=json-render-diagnostics "${cargo_args[@]}" \
  | jq -r 'select(.reason == "compiler-artifact" and .profile.test and .executable != null)
           | [.target.name, .executable, (.manifest_path | sub("/Cargo.toml$"; ""))] | @tsv')"
[ -n "$list" ] || { echo "test: cargo built no test binary for: ${cargo_args[*]:-the workspace}" >&2; exit 1; }

# Slowest first (seconds measured one at a time on 2 EPYC cores), so that no long binary starts
# last; the rest keep cargo's order.
slow=(distributed:207 resume:83 soak:76 tools:74 remote:70 learning:48 erher_learner:34 storage:31)
ordered=()
for entry in "${slow[@]}"; do
  while IFS= read -r line; do ordered+=("$line"); done < <(awk -F'\t' -v n="${entry%%:*}" '$1 == n' <<<"$list")
done
while IFS= read -r line; do
  name="${line%%$'\t'*}"
  case " ${slow[*]} " in *" $name:"*) ;; *) ordered+=("$line") ;; esac
done <<<"$list"

export CARGO="${CARGO:-$(command -v cargo)}"  # what the test helpers build with, as under cargo test
logs="$(mktemp -d)"
trap 'rm -rf "$logs"' EXIT
declare -A name_of=() dir_of=() start_of=() log_of=()
k=0
failed=()
t0=$SECONDS

run_one() {  # log exe dir: the binary in its package directory, as cargo test runs it
  cd "$3" && exec "$2" "${bin_args[@]}" >"$1" 2>&1
}

reap() {
  local pid rc=0
  wait -n -p pid || rc=$?
  local name="${name_of[$pid]}"
  echo "test: ---- $name (${dir_of[$pid]#"$repo"/}): $((SECONDS - start_of[$pid])) s, exit $rc ----"
  cat "${log_of[$pid]}"
  if [ "$rc" -ne 0 ]; then failed+=("$name"); fi
  unset "name_of[$pid]"
}

echo "test: ${#ordered[@]} test binaries in $lanes lanes"
for line in "${ordered[@]}"; do
  IFS=$'\t' read -r name exe dir <<<"$line"
  while [ "${#name_of[@]}" -ge "$lanes" ]; do reap; done
  k=$((k + 1))
  run_one "$logs/$k.out" "$exe" "$dir" &
  log_of[$!]="$logs/$k.out"; name_of[$!]="$name"; dir_of[$!]="$dir"; start_of[$!]=$SECONDS
done
while [ "${#name_of[@]}" -gt 0 ]; do reap; done

# Doc tests, as cargo test runs them after the binaries (unless the selection names targets).
case " ${cargo_args[*]} " in
  *" --test "* | *" --tests "* | *" --lib "* | *" --bin "* | *" --bins "* | *" --example "* | *" --examples "*) ;;
  *) cargo test --release --all-features --doc "${cargo_args[@]}" -- "${bin_args[@]}" || failed+=("doc-tests") ;;
esac

read -r passed fail ignored < <(cat "$logs"/*.out | awk '/^test result:/ {p += $4; f += $6; i += $8} END {print p+0, f+0, i+0}')
echo "test: $passed passed, $fail failed, $ignored ignored in ${#ordered[@]} binaries, $((SECONDS - t0)) s in $lanes lanes"
if [ "${#failed[@]}" -gt 0 ]; then
  echo "test: FAILED: ${failed[*]}" >&2
  exit 1
fi
