#!/usr/bin/env bash
# Makes the pictures in this folder (used by sim_bridge/README.md): one random-policy
# episode of every task, seed 3. Run from anywhere: sim_bridge/docs/render.sh
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
py="${PYTHON:-$here/../../.venv/bin/python}"
cd "$here/.."
"$py" -m macfn_bridge render --task food-collection-sparse --seed 3 --size 192 --fps 6 --out docs/food-collection-sparse.gif
for task in point-robot robot-navigation-sparse food-collection-sparse predator-prey-sparse \
            reacher-2x1-sparse swimmer-2x1-sparse hopper-3x1-sparse; do
  frame=-1
  [ "$task" = hopper-3x1-sparse ] && frame=10  # it falls (and the episode ends) early; show it mid-hop
  "$py" -m macfn_bridge render --task "$task" --seed 3 --size 192 --frame "$frame" --out "docs/$task.png"
done
