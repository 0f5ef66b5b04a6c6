#!/usr/bin/env bash
# Runs every test of erher: installs what is missing (deploy/setup.sh), builds the workspace
# (binaries included: the integration tests run them as real processes), then `cargo test`.
# Extra arguments go to `cargo test` (e.g. `deploy/test.sh -p erher-learner`).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
bash deploy/setup.sh
# shellcheck source=/dev/null
source "${ERHER_DEPS:-.deps}/env.sh"
cargo build --workspace --bins --quiet
cargo test --workspace "$@"
