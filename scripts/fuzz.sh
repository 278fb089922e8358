#!/usr/bin/env bash
# Runs every fuzz target (or those named) for RUNS executions each (default 1,000,000) and
# prints one summary line per target. Needs cargo-fuzz (`cargo install cargo-fuzz`); the
# stable toolchain serves with RUSTC_BOOTSTRAP=1. See fuzz/README.md.
#   scripts/fuzz.sh [RUNS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
runs="${1:-1000000}"
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(ls fuzz_targets | sed 's/\.rs$//')
fi
export RUSTC_BOOTSTRAP=1
cargo fuzz build >/dev/null
mkdir -p logs
for t in "${targets[@]}"; do
    # Parsers of compressed formats (deflate inflates up to ~1000x) get a larger allocation cap.
    case "$t" in
        npz_dataset|checkpoint) malloc_mb=64 ;;
        *) malloc_mb=8 ;;
    esac
    mkdir -p "corpus/$t"
    status=ok
    cargo fuzz run "$t" "corpus/$t" "seeds/$t" -- \
        -runs="$runs" -max_total_time=600 -max_len=8192 -timeout=1 -rss_limit_mb=1024 \
        -malloc_limit_mb="$malloc_mb" -print_final_stats=1 \
        >"logs/$t.log" 2>&1 || status=FAILED
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "logs/$t.log" | grep -o '[0-9]*$' || echo "?")
    secs=$(grep -o 'Done [0-9]* runs in [0-9]* second' "logs/$t.log" | grep -o 'in [0-9]*' | grep -o '[0-9]*' || echo "?")
    cov=$(grep -o 'cov: [0-9]*' "logs/$t.log" | tail -1 | grep -o '[0-9]*' || echo "?")
    corpus=$(ls "corpus/$t" | wc -l)
    echo "$t: $status, $execs executions in ${secs}s, coverage $cov edges, corpus $corpus files (log: fuzz/logs/$t.log)"
done
