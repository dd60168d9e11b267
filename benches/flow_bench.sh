#!/usr/bin/env bash
# Flow-core bench: macfn-flow (Rust) and its PyTorch peer, same shapes, same
# machine, same thread counts, one command; prints both and the ratios.
#
#   bash benches/flow_bench.sh [--quick]
#
# PyTorch is not a project dependency. It is looked for in $TORCH_PY (default
# /tmp/torchvenv/bin/python); install it there once with
#   python3 -m venv /tmp/torchvenv
#   /tmp/torchvenv/bin/pip install torch --index-url https://download.pytorch.org/whl/cpu
# and if that index is unreachable, from PyPI: /tmp/torchvenv/bin/pip install torch
# (the PyPI wheel carries CUDA libraries; only its CPU path is used here).
set -euo pipefail
cd "$(dirname "$0")/.."
QUICK=${1:-}
TORCH_PY=${TORCH_PY:-/tmp/torchvenv/bin/python}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/tmp/target-flow}
OUT=$(mktemp -d)
echo "# $(date -u +%FT%TZ) $(uname -n), $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2), load $(cut -d' ' -f1-3 /proc/loadavg)"
cargo bench -q -p macfn-flow --bench flow -- $QUICK | tee "$OUT/rust.txt"
if [ -x "$TORCH_PY" ]; then
  for t in 1 2; do
    echo "# torch, threads $t, load $(cut -d' ' -f1-3 /proc/loadavg)"
    SCALING=""; [ "$t" = 2 ] && SCALING=--scaling
    "$TORCH_PY" benches/flow_torch.py --threads "$t" $QUICK $SCALING | tee -a "$OUT/torch.txt"
  done
else
  echo "# no PyTorch at $TORCH_PY: install it as described at the top of this script" >&2
fi
python3 - "$OUT" <<'PY'
import sys, re
out = sys.argv[1]
vals = {}
for name in ("rust.txt", "torch.txt"):
    try:
        for line in open(f"{out}/{name}"):
            if line.startswith("RESULT "):
                _, k, v = line.split()
                vals[k] = float(v)
    except FileNotFoundError:
        pass
print("\n## ratios (PyTorch time / macfn-flow time; > 1 means macfn-flow is faster)")
print("| measure | macfn-flow | PyTorch | ratio |")
for k in sorted(vals):
    if not k.startswith("rust."):
        continue
    tk = "torch." + k[5:]
    if tk in vals and vals[k] > 0:
        print(f"| {k[5:]} | {vals[k]:.4g} | {vals[tk]:.4g} | {vals[tk] / vals[k]:.2f} |")
for od in (4, 18, 30):
    for t in (1, 2):
        r, tt = vals.get(f"rust.decision_bf16.o{od}.t{t}.median_ms"), vals.get(f"torch.decision.o{od}.t{t}.median_ms")
        if r and tt:
            print(f"| decision_bf16.o{od}.t{t} vs torch f32 | {r:.4g} | {tt:.4g} | {tt / r:.2f} |")
best = lambda pre: min((v for k, v in vals.items() if re.fullmatch(pre, k)), default=None)
for od in (4, 18, 30):
    r, t = best(rf"rust\.decision(_bf16)?\.o{od}\.t\d\.median_ms"), best(rf"torch\.decision\.o{od}\.t\d\.median_ms")
    if r and t:
        print(f"| decision obs {od}, best thread count each | {r:.4g} | {t:.4g} | {t / r:.2f} |")
r, t = best(r"rust\.train\.n2\.t\d\.s"), best(r"torch\.train\.n2\.t\d\.s")
if r and t:
    print(f"| training N=2, best thread count each (s/update) | {r:.4g} | {t:.4g} | {t / r:.2f} |")
PY
echo "# done, load $(cut -d' ' -f1-3 /proc/loadavg)"
