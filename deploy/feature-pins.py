#!/usr/bin/env python3
"""Checks that the feature pins keep one build of every third-party crate (called by deploy/test.sh).

    deploy/feature-pins.py            # exit 0: the pins hold; 1: what to pin, printed; 2: bad usage

deploy/launch.sh builds the binaries without the `remote` feature; deploy/test.sh then builds them
with it, plus the test binaries and the MuJoCo-free learner. Cargo unifies features per build, so a
feature that zenoh or a test-only crate switches on in a crate the binaries share (tokio's `net`,
memchr's `default`, a host-side rand_core's `getrandom`) changes that crate's build and compiles it
again, with everything above it: one such feature on the host side rebuilt tch's build script, the
libtorch shim (~110 s), tch and iceoryx2 (issue 26). The pins in common/Cargo.toml and
learner/Cargo.toml ask for those features in every build. This script compares cargo's unit
graphs (`--unit-graph`, an unstable flag: RUSTC_BOOTSTRAP=1 for this query only; nothing is
compiled) and fails, naming the crate and the features to pin, when a registry crate that the
launch built would be compiled again by the tests' build, or the MuJoCo-free learner needs a
registry crate that the tests' build did not make.
"""

import json
import os
import subprocess
import sys

LAUNCH = ["-p", "erher-learner", "-p", "erher-actor", "--bins"]  # as deploy/launch.sh builds
TESTS = ["--workspace", "--all-features", "--bins", "--tests", "--examples"]  # as deploy/test.sh
NO_MUJOCO = ["-p", "erher-learner", "--no-default-features", "--features", "remote", "--bins"]


def unit_graph(args):
    env = dict(os.environ, RUSTC_BOOTSTRAP="1")
    cmd = [os.environ.get("CARGO", "cargo"), "build", "--release", "-Z", "unstable-options", "--unit-graph", *args]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"feature-pins: `{' '.join(cmd)}` failed:\n{out.stderr}")
    units = json.loads(out.stdout)["units"]
    memo = {}

    def key(i):  # what cargo's metadata hash depends on: the unit and, recursively, its deps
        if i not in memo:
            u = units[i]
            deps = tuple(sorted(key(d["index"]) for d in u["dependencies"]))
            memo[i] = hash((ident(u), tuple(sorted(u["features"])), deps))
        return memo[i]

    return units, [key(i) for i in range(len(units))]


def ident(u):
    return (u["pkg_id"], u["target"]["name"], u["mode"], json.dumps(u["profile"], sort_keys=True))


def name(u):
    return u["pkg_id"].rsplit("#", 1)[-1]


def side(u):
    # The unit graph has no host marker without --target; build scripts and proc macros get the
    # build-override profile, which leaves codegen-units to rustc ([profile.release] sets 4).
    return "host" if u["profile"]["codegen_units"] is None else "target"


def registry(u):
    return not u["pkg_id"].startswith("path+")


def rebuilt(base, new):
    """Units of `new` that `base` has under the same identity but a different hash."""
    (bu, bk), (nu, nk) = base, new
    have, idents = set(bk), {ident(u) for u in bu}
    out = []
    for u, k in zip(nu, nk):
        # A build script's own compile differs with the features of a new variant of its crate
        # (a target-side syn for a test-only crate): seconds, and nothing above it is the launch's.
        if k in have or not registry(u) or ident(u) not in idents or u["target"]["name"] == "build-script-build":
            continue
        out.append(u)
    return out


def roots(base, new):
    """Units of `new` that switch on features their namesakes in `base` lack."""
    (bu, bk), (nu, nk) = base, new
    have, feats = set(bk), {}
    for u in bu:
        feats.setdefault(ident(u), set()).update(u["features"])
    for u, k in zip(nu, nk):
        if k in have or ident(u) not in feats or not registry(u):
            continue
        extra = sorted(set(u["features"]) - feats[ident(u)])
        if extra:
            yield f"{name(u)} ({side(u)} side): {', '.join(extra)}"


def main():
    if sys.argv[1:] in (["-h"], ["--help"]):
        print(__doc__.strip())
        return
    if sys.argv[1:]:
        print(f"feature-pins: takes no arguments (got {' '.join(sys.argv[1:])}); --help says what it checks", file=sys.stderr)
        sys.exit(2)
    launch, tests, no_mujoco = unit_graph(LAUNCH), unit_graph(TESTS), unit_graph(NO_MUJOCO)
    failed = False
    again = rebuilt(launch, tests)
    if again:
        failed = True
        print("feature-pins: the tests' build would compile again what deploy/launch.sh built:", file=sys.stderr)
        for u in sorted({f"  {name(u)} ({u['target']['name']}, {side(u)} side)" for u in again}):
            print(u, file=sys.stderr)
        print("because it switches on (pin these in common/Cargo.toml, host side in learner/Cargo.toml):", file=sys.stderr)
        for r in sorted(set(roots(launch, tests))):
            print(f"  {r}", file=sys.stderr)
    have = set(tests[1])
    extra = sorted({name(u) for u, k in zip(*no_mujoco) if k not in have and registry(u)})
    if extra:
        failed = True
        print(f"feature-pins: the MuJoCo-free learner would compile again: {', '.join(extra)}", file=sys.stderr)
        for r in sorted(set(roots(tests, no_mujoco))):
            print(f"  it switches on {r}", file=sys.stderr)
    if failed:
        sys.exit(1)
    print(f"feature-pins: the tests' build reuses every third-party crate of the launch's ({len(launch[0])} units)")


if __name__ == "__main__":
    main()
