#!/usr/bin/env bash
# Benchmarks the actor/learner transport: iceoryx2 (the real EpisodeSink/EpisodeSource and
# WeightsPublisher/WeightsSubscriber) against a Unix-domain-socket baseline, in one process.
#
#   deploy/bench-transport.sh [--episodes N] [--paced N] [--weights-rounds N] [--reps N]
#
# Installs what is missing (deploy/setup.sh), builds the bench_transport example in release and runs it
# with the given arguments (see `--help`). The binary removes its runs' shared memory itself.
# Honours CARGO_TARGET_DIR. On a shared host, read the printed figures as ratios.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
cargo build --quiet --release -p erher-common -p erher-learner --example bench_transport
bin="${CARGO_TARGET_DIR:-$repo/target}/release/examples/bench_transport"
exec "$bin" "$@"
