#!/usr/bin/env bash
# The whole test suite: set up, the lints (rustfmt, clippy, strict mypy on the bridge),
# then the Rust tests (unit, bags, cross-process tests over real DDS) and the bridge's
# pytest suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
source "$root/scripts/env.sh"
cd "$root"
echo "== lints: cargo fmt --check, cargo clippy -D warnings, mypy --strict (sim_bridge)"
cargo fmt --all --check
cargo clippy --release --locked --workspace --all-targets --all-features -- -D warnings
"$MACFN_PYTHON" -m mypy --config-file sim_bridge/pyproject.toml sim_bridge/macfn_bridge
echo "== tests: cargo test --release (workspace)"
cargo test --release --locked --workspace
echo "== tests: pytest sim_bridge"
"$MACFN_PYTHON" -m pytest -q sim_bridge/tests
echo "== all tests passed"
