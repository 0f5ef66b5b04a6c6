#!/usr/bin/env bash
# Runs every test of erher: installs what is missing (deploy/setup.sh), builds the workspace
# (binaries included: the integration tests run them as real processes), then the test binaries
# in parallel lanes (deploy/test-lanes.sh).
# Extra arguments select what runs: `deploy/test.sh -p erher-learner`, `deploy/test.sh --test
# distributed -- launch_` (after `--`: arguments of each test binary, e.g. a name filter).
# Everything is built in the release profile, the one deploy/launch.sh builds, so that the tests
# after a launch reuse its build of every dependency (the feature pins in common/Cargo.toml and
# learner/Cargo.toml keep the tests' feature set equal to the binaries'). A plain `cargo test`
# (debug profile) works too, with a build of its own.
set -euo pipefail
case "${1:-}" in -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;; esac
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
# The tests' build must reuse every third-party crate that deploy/launch.sh built (the feature
# pins in common/Cargo.toml and learner/Cargo.toml); this checks cargo's plan, compiling nothing.
python3 deploy/feature-pins.py
# One build of everything the tests run, in one cargo invocation: the binaries (the integration
# tests start them as processes), the test binaries and the examples, all with the remote
# transport (`--all-features` is the `remote` feature of the three crates, the same feature set as
# launch.sh --listen). One invocation lets cargo compile the test-only crates (prost-build, protox,
# proptest) and the crates' test builds on the second core while the first is on zenoh's chain of
# large crates; separate builds ran them one after another (issue 26). The marker keeps every later
# build in this target folder with the remote feature (deploy/cargo-features.sh: why).
# shellcheck source=cargo-features.sh
source deploy/cargo-features.sh
# A selection (`deploy/test.sh -p erher-learner`) builds only the binaries here and leaves its test
# binaries to deploy/test-lanes.sh.
targets=(--bins --tests --examples)
case "${1:-}" in "" | --) ;; *) targets=(--bins) ;; esac
cargo build --release --workspace --all-features "${targets[@]}" --quiet
touch "$(erher_remote_marker release)"
# The learner without the `env` feature links no MuJoCo: erher-actor is not in its dependency
# tree, it builds with MuJoCo's headers off the include path (MUJOCO_INCLUDE_DIR pointing
# nowhere makes erher-actor's build script fail), and the binary does not load libmujoco. With the
# remote transport: a learner on a machine without MuJoCo learns from remote actors. After the
# build above only erher-learner itself compiles again. Warnings of this build are errors too:
# clippy (`--workspace --all-targets`) sees only the default features, so code that only the
# MuJoCo side uses would go unnoticed here.
nomj_log=$(mktemp)
MUJOCO_INCLUDE_DIR=/nonexistent/no-mujoco-here cargo build --release -p erher-learner --no-default-features --features remote --bins --quiet 2>"$nomj_log" \
  || { cat "$nomj_log" >&2; exit 1; }
if grep -q '^warning' "$nomj_log"; then
  cat "$nomj_log" >&2; echo "test: erher-learner --no-default-features builds with warnings (above)" >&2; exit 1
fi
rm -f "$nomj_log"
if ldd "${CARGO_TARGET_DIR:-target}/release/erher-learner" | grep -q mujoco; then
  echo "test: erher-learner --no-default-features links libmujoco" >&2; exit 1
fi
echo "test: erher-learner builds and links without MuJoCo (--no-default-features)"
# Puts the learner with MuJoCo back in place of the one just checked (nothing compiles: cargo
# links the built binary into target/release/ again).
cargo build --release --workspace --all-features --bins --quiet
# The test binaries, in parallel lanes (deploy/test-lanes.sh: why, and its arguments).
exec bash deploy/test-lanes.sh "$@"
