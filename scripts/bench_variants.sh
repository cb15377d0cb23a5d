#!/usr/bin/env bash
# Measures several builds or settings of kinehand against each other in one run, alternating,
# as docs/PERFORMANCE.md asks of every speed claim: per variant and round,
# `kinehand bench --rates 30,90,250,800,1000,1500 --seconds 5 ARGS` and
# `kinehand bench --rate 3000 --seconds 10 ARGS`; then one table row per rate and variant
# (p50, p99, ok/s, late, lost, service CPU; the rounds separated by ";").
#
#   scripts/bench_variants.sh ROUNDS NAME:CHECKOUT:ARGS [NAME:CHECKOUT:ARGS ...]
#   e.g. scripts/bench_variants.sh 3 "old:/work/base:" "new:.:" "new-fp32:.:--model DIR"
#
# Each CHECKOUT must hold a built target/release/kinehand; nothing else should run on the
# machine. Output: $OUT (default target/variants) keeps every run's full output.
set -euo pipefail
rounds=$1
shift
out=$(mkdir -p "${OUT:-target/variants}" && cd "${OUT:-target/variants}" && pwd)
for r in $(seq "$rounds"); do
    for v in "$@"; do
        name=${v%%:*}
        rest=${v#*:}
        dir=${rest%%:*}
        read -r -a args <<< "${rest#*:}"
        (cd "$dir" && target/release/kinehand bench --rates 30,90,250,800,1000,1500 \
            --seconds 5 "${args[@]}") > "$out/$name-$r.txt" 2>&1
        (cd "$dir" && target/release/kinehand bench --rate 3000 --seconds 10 "${args[@]}") \
            > "$out/$name-3000-$r.txt" 2>&1
        echo "$(date +%T) $name round $r: $(tail -n 1 "$out/$name-3000-$r.txt")"
    done
done
names=()
for v in "$@"; do names+=("${v%%:*}"); done
python3 - "$out" "${names[@]}" <<'PY'
import glob, re, sys
out, names = sys.argv[1], sys.argv[2:]
row = re.compile(r"^ +(\d+) +[\d.]+ +([\d.]+) +([\d.]+) +([\d.]+) +[\d.]+ +[\d.]+ +\d+ +(\d+) +\d+ +(\d+) +(\d+)% +\d+%")
rows = {}
for n in names:
    files = sorted(glob.glob(f"{out}/{n}-[0-9]*.txt"))
    for f in [f for f in files if "-3000-" not in f] + [f for f in files if "-3000-" in f]:
        for line in open(f):
            m = row.match(line)
            if m:
                rows.setdefault((int(m[1]), n), []).append(m.groups()[1:])
print("| rate | variant | p50 ms | p99 ms | ok/s | late | lost | service CPU % |")
print("|---|---|---|---|---|---|---|---|")
for rate in sorted({k[0] for k in rows}):
    for n in names:
        v = rows.get((rate, n), [])
        if v:
            cols = ["; ".join(x[i] for x in v) for i in (1, 2, 0, 3, 4, 5)]
            print(f"| {rate} | {n} | " + " | ".join(cols) + " |")
PY
