#!/usr/bin/env bash
# The speed comparison every speed claim is measured with: builds OLD_REV in a git worktree
# and this working tree, both in release, then runs the same `nerf` command with each binary,
# interleaved (old, new, old, new, ...), and prints each run, the medians and new/old ratios.
#
#   scripts/compare.sh OLD_REV [ROUNDS] [-- NERF ARGS...]
#
# NERF ARGS is one `nerf` command line in which `{out}` is replaced by a fresh folder per run.
# The default trains `fast` for 300 steps on lego at --downscale 4 (the procedural scene when
# ../shared/data/lego is absent). For a `train` command the training seconds come from the
# run's log.csv (steps only, no loading or evaluation), and training rays per second are
# `steps x rays_per_step / seconds`; for any command the wall-clock seconds are reported too.
# OLD_BIN=PATH uses that binary (built earlier from OLD_REV) instead of building OLD_REV.
# Noise: the machine has 2 cores and other processes; check `uptime` first, and prefer
# ratios of medians from one run of this script over absolute figures from different runs.
source "$(dirname "$0")/common.sh"
ensure_packages "${BUILD_PACKAGES[@]}" "${PLOT_PACKAGES[@]}"
ensure_rust

if [ $# -lt 1 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
    sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
old_rev="$1"
shift
rounds=5
if [ $# -gt 0 ] && [ "$1" != "--" ]; then
    rounds="$1"
    shift
fi
[ $# -gt 0 ] && [ "$1" = "--" ] && shift
old_sha="$(git rev-parse --verify "$old_rev^{commit}")" || {
    echo "error: $old_rev is not a commit of this repository" >&2
    exit 1
}

work="$(mktemp -d "${TMPDIR:-/tmp}/nerf-compare.XXXXXX")"
cleanup() {
    git worktree remove --force "$work/old" >/dev/null 2>&1 || true
    rm -rf "$work"
}
trap cleanup EXIT

if [ $# -eq 0 ]; then
    data="${NERF_DATA:-../shared/data}/lego"
    if [ -d "$data" ]; then
        data="$(cd "$data" && pwd)"
        set -- train --data "$data" --out '{out}' --preset fast --downscale 4 --steps 300 --seed 0
    else
        echo "note: $data is absent: comparing on the procedural scene" >&2
        set -- train --data "$work/scene" --out '{out}' --preset fast --steps 300 --seed 0
        need_scene=1
    fi
fi

if [ -n "${OLD_BIN:-}" ]; then
    [ -x "$OLD_BIN" ] || {
        echo "error: OLD_BIN=$OLD_BIN is not an executable file" >&2
        exit 1
    }
    echo "using $OLD_BIN for $old_rev ($old_sha); building this tree, release..." >&2
    old_bin="$OLD_BIN"
else
    echo "building $old_rev ($old_sha) in a worktree and this tree, release..." >&2
    git worktree add --detach --quiet "$work/old" "$old_sha"
    (cd "$work/old" && cargo build --release --quiet -p nerf-cli)
    old_bin="$work/old/target/release/nerf"
fi
cargo build --release --quiet -p nerf-cli
new_bin="$(pwd)/target/release/nerf"
if [ "${need_scene:-0}" = 1 ]; then
    "$new_bin" scene --out "$work/scene" >/dev/null
fi

echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) CPUs; $(uptime | sed 's/.*load/load/')" >&2
echo "command: nerf $*" >&2
results="$work/results.tsv"
for round in $(seq 1 "$rounds"); do
    for which in old new; do
        bin="$old_bin"
        [ "$which" = new ] && bin="$new_bin"
        out="$work/run-$which-$round"
        args=()
        for a in "$@"; do args+=("${a//\{out\}/$out}"); done
        start=$(date +%s.%N)
        "$bin" "${args[@]}" >"$out.stdout" 2>"$out.stderr" || {
            echo "error: the $which binary failed (round $round): nerf ${args[*]}" >&2
            tail -5 "$out.stderr" >&2
            exit 1
        }
        wall=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN {printf "%.3f", b - a}')
        train_s=nan
        rays_s=nan
        if [ -f "$out/log.csv" ]; then
            # The last row's step and seconds; rays per step from the run's config.
            read -r step train_s < <(tail -n 1 "$out/log.csv" | awk -F, '{print $1, $2}')
            rps=$(sed -n 's/^rays_per_step *= *\([0-9]*\).*/\1/p' "$out/config.toml" 2>/dev/null | head -n 1)
            if [ -n "$rps" ]; then
                rays_s=$(awk -v n="$step" -v r="$rps" -v s="$train_s" 'BEGIN {printf "%.1f", n * r / s}')
            fi
        fi
        printf '%s\t%s\t%.3f\t%s\t%s\n' "$which" "$round" "$wall" "$train_s" "$rays_s" >>"$results"
        printf 'round %s %s: wall %.1f s, training %s s, %s rays/s\n' "$round" "$which" "$wall" \
            "$train_s" "$(printf '%.0f' "$rays_s" 2>/dev/null || echo nan)" >&2
    done
done

median() { # column number, binary name
    awk -F'\t' -v c="$1" -v w="$2" '$1 == w && $c != "nan" {print $c}' "$results" | sort -g |
        awk '{v[NR] = $1} END {if (NR == 0) print "nan"; else if (NR % 2) print v[(NR + 1) / 2]; else print (v[NR / 2] + v[NR / 2 + 1]) / 2}'
}
echo
echo "medians over $rounds interleaved rounds (old = $old_rev ${old_sha:0:10}, new = this tree):"
printf '%-22s %14s %14s %12s\n' "measure" "old" "new" "new/old"
for spec in "3:wall seconds" "4:training seconds" "5:training rays/s"; do
    col="${spec%%:*}"
    name="${spec#*:}"
    o=$(median "$col" old)
    n=$(median "$col" new)
    ratio=nan
    if [ "$o" != nan ] && [ "$n" != nan ]; then
        ratio=$(awk -v n="$n" -v o="$o" 'BEGIN {printf "%.4f", n / o}')
    fi
    printf '%-22s %14.2f %14.2f %12.3f\n' "$name" "$o" "$n" "$ratio" 2>/dev/null ||
        printf '%-22s %14s %14s %12s\n' "$name" "$o" "$n" "$ratio"
done
