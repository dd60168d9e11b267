#!/usr/bin/env bash
# The main job: set up, then one closed CTDE loop on robot-navigation-sparse with
# 2 agents (bridge, 2 agent processes, recorder, trainer), printing the greedy
# test return before and after training and where the files went.
# Extra arguments go to `macfn launch` (e.g. --set rounds=8, --domain-id 7).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
source "$root/scripts/env.sh"
cd "$root"
exec "$MACFN_BIN" launch launch/demo.toml "$@"
