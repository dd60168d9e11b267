#!/usr/bin/env bash
# Installs everything macfn needs on a fresh machine: a Python venv (.venv) with
# rclpy (ROS 2 Jazzy wheels), the simulators and the bag readers, the bridge
# package, and a release build of the `macfn` binary. Safe to run again.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
py="${PYTHON:-python3}"
stamp=".venv/.macfn-requirements"
if [ ! -x .venv/bin/python ] || ! cmp -s requirements.txt "$stamp"; then
  echo "== setup: Python venv in .venv (rclpy, mpe2, mcap; a few minutes the first time)"
  "$py" -m venv .venv
  .venv/bin/pip install --quiet --disable-pip-version-check -r requirements.txt
  cp requirements.txt "$stamp"
fi
.venv/bin/pip install --quiet --disable-pip-version-check --no-deps -e sim_bridge
echo "== setup: cargo build --release (the macfn binary)"
cargo build --release --locked --bin macfn
