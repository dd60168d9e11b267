# Sourced by the scripts: where the venv's python and the topic contract are.
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export MACFN_PYTHON="$root/.venv/bin/python"
export MACFN_TOPICS="$root/msgs/topics.toml"
export MACFN_BIN="$root/target/release/macfn"
