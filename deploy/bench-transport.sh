#!/usr/bin/env bash
# Benchmarks the actor/learner transport: iceoryx2 (the real EpisodeSink/EpisodeSource and
# WeightsPublisher/WeightsSubscriber) against a Unix-domain-socket baseline, in one process.
#
#   deploy/bench-transport.sh [--episodes N] [--paced N] [--weights-rounds N] [--reps N]
#
# Installs what is missing (deploy/setup.sh), builds the bench_transport example in release and runs it
# with the given arguments (`--help` lists them once it is built). The binary removes its runs' shared memory itself.
# Honours CARGO_TARGET_DIR. On a shared host, read the printed figures as ratios.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
case "${1:-}" in
  -h|--help)  # this header, then the benchmark's own flags if it is built (no setup, no build)
    sed -n '2,/^[^#]/{/^#/p}' "$0"
    b="${CARGO_TARGET_DIR:-$repo/target}/release/examples/bench_transport"
    if [ -x "$b" ] && [ -f "${ERHER_DEPS:-.deps}/env.sh" ]; then
      # shellcheck source=/dev/null
      source "${ERHER_DEPS:-.deps}/env.sh"; echo; exec "$b" --help
    fi
    exit 0 ;;
esac

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
# shellcheck source=cargo-features.sh
source deploy/cargo-features.sh
erher_build release 1 --quiet --release -p erher-common -p erher-learner --example bench_transport
bin="${CARGO_TARGET_DIR:-$repo/target}/release/examples/bench_transport"
exec "$bin" "$@"
