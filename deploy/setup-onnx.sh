#!/usr/bin/env bash
# Makes the Python venv that checks ONNX exports (`deploy/check_onnx.py`): `$ERHER_DEPS/onnx-venv`
# (default <repo>/.deps/onnx-venv) with onnxruntime and numpy from PyPI, pinned below.
# Idempotent and quiet when the venv is complete; the tests run it themselves
# (`tests/tests/onnx.rs`). Prints the venv's python on stdout.
#
#   bash deploy/setup-onnx.sh            # → /…/.deps/onnx-venv/bin/python
#   .deps/onnx-venv/bin/python deploy/check_onnx.py RUN/policy/policy.onnx --inputs IN.npz
set -euo pipefail
case "${1:-}" in -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;; esac

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
deps="${ERHER_DEPS:-$repo/.deps}"
venv="$deps/onnx-venv"
# What the venv holds; a venv made for another list is made again.
reqs=(onnxruntime==1.32.0 numpy==2.4.6)
mkdir -p "$deps"
# One setup at a time per deps folder (two test processes at once wait for each other here);
# the lock is the kernel's (flock), released when this shell exits however it exits.
exec 9>"$deps/.setup-onnx.lock"
flock 9

say() { echo "setup-onnx: $*" >&2; }
die() { echo "setup-onnx: error: $*" >&2; exit 1; }

marker="$venv/.complete"
want="${reqs[*]}"
if [ -x "$venv/bin/python" ] && [ -f "$marker" ] && [ "$(cat "$marker")" = "$want" ]; then
  echo "$venv/bin/python"
  exit 0
fi

# ---- python3-venv (Debian) -------------------------------------------------------------------
command -v python3 >/dev/null || die "python3 not found (install Debian's python3)"
if ! dpkg-query -W -f='${Status}' python3-venv 2>/dev/null | grep -q "install ok installed"; then
  say "installing Debian package: python3-venv"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null || die "apt-get update failed"
  apt-get install -y -qq --no-install-recommends python3-venv >/dev/null \
    || die "apt-get install python3-venv failed"
fi

# ---- the venv --------------------------------------------------------------------------------
# An incomplete venv (interrupted, or of another list) is made from scratch; the marker is
# written last, so a venv with a marker is whole.
say "making $venv (${reqs[*]} from PyPI)"
rm -rf "$venv"
python3 -m venv "$venv" || die "python3 -m venv $venv failed"
"$venv/bin/python" -m pip install -q --disable-pip-version-check --no-input --only-binary=:all: "${reqs[@]}" \
  || die "pip install ${reqs[*]} into $venv failed"
"$venv/bin/python" -c "import onnxruntime, numpy" || die "$venv: onnxruntime or numpy does not import"
echo "$want" > "$marker.tmp"
mv "$marker.tmp" "$marker"
echo "$venv/bin/python"
