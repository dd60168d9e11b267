#!/bin/sh
# Seeds for the fuzzer: small synthetic bags (zstd, plain) and truncated copies (a killed recorder).
set -e
cd "$(dirname "$0")"
mkdir -p corpus/read_bag
for c in zstd none; do
    f="$PWD/corpus/read_bag/seed_$c.mcap"
    cargo bench -q --manifest-path ../Cargo.toml -p macfn-bags --bench bags_reader -- \
        --out "$f" --episodes 3 --steps 4 --repeat 1 --compression "$c" >/dev/null
    head -c "$(( $(wc -c < "$f") * 2 / 3 ))" "$f" > "corpus/read_bag/seed_${c}_cut.mcap"
done
ls -l corpus/read_bag
