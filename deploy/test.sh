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
# The learner without the `env` feature links no MuJoCo: erher-actor is not in its dependency
# tree, it builds with MuJoCo's headers off the include path (MUJOCO_INCLUDE_DIR pointing
# nowhere makes erher-actor's build script fail), and the binary does not load libmujoco.
if cargo tree -p erher-learner --no-default-features -e normal --prefix none | grep -q '^erher-actor '; then
  echo "test: erher-learner --no-default-features still depends on erher-actor" >&2; exit 1
fi
MUJOCO_INCLUDE_DIR=/nonexistent/no-mujoco-here cargo build -p erher-learner --no-default-features --bins --quiet
if ldd "${CARGO_TARGET_DIR:-target}/debug/erher-learner" | grep -q mujoco; then
  echo "test: erher-learner --no-default-features links libmujoco" >&2; exit 1
fi
echo "test: erher-learner builds and links without MuJoCo (--no-default-features)"
cargo build --workspace --bins --quiet
cargo test --workspace "$@"
