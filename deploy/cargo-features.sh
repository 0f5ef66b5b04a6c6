# shellcheck shell=bash
# Sourced by the scripts that build the binaries: `erher_build PROFILE REMOTE CARGO_ARGS...` runs
# `cargo build CARGO_ARGS...` with the remote transport when REMOTE is 1, or when this target
# folder has built it before.
#
# The remote transport (Zenoh: `erher-learner train --listen`, `erher-actor run --connect`) is the
# `remote` cargo feature. Zenoh and the crates only it needs are ~40 % of a fresh build, which the
# default run (actors on this host) does not use, so a plain launch builds without it; `launch.sh
# --listen`, `actors.sh`, `bench-transport.sh` and the tests build with it. Once a target folder
# has the remote build (the marker `target/<profile>/.erher-remote`), every later build there
# keeps it: the two variants never replace each other's `target/<profile>/erher-*` under running
# processes (the tests' lanes launch runs side by side), and switching back would relink for
# nothing (cargo keeps both variants' compiled crates).
ERHER_REMOTE_FEATURES="erher-learner/remote,erher-actor/remote"

erher_remote_marker() {  # PROFILE
  echo "${CARGO_TARGET_DIR:-$repo/target}/$1/.erher-remote"
}

erher_build() {  # PROFILE REMOTE(0|1) CARGO_BUILD_ARGS...
  local profile="$1" remote="$2"; shift 2
  local marker; marker=$(erher_remote_marker "$profile")
  local features=()
  if [ "$remote" = 1 ] || [ -e "$marker" ]; then features=(--features "$ERHER_REMOTE_FEATURES"); fi
  cargo build "$@" "${features[@]}" || return
  if ((${#features[@]})); then mkdir -p "$(dirname "$marker")" && touch "$marker"; fi
}
