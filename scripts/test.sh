#!/usr/bin/env bash
# The whole test suite: set up, then the Rust tests (unit, bags, cross-process
# tests over real DDS) and the bridge's pytest suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
source "$root/scripts/env.sh"
cd "$root"
echo "== tests: cargo test --release (workspace)"
cargo test --release --locked --workspace
echo "== tests: pytest sim_bridge"
"$MACFN_PYTHON" -m pytest -q sim_bridge/tests
echo "== all tests passed"
