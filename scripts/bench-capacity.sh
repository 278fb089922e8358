#!/usr/bin/env bash
# What each setting of the fast preset buys and costs: one setting changed at a time, every
# run trained for the same number of steps.
#
#   scripts/bench-capacity.sh [PART...]  (parts: lego200 lego800 fern lego200-10min
#   lego800-grid lab360-table; default lego200)
#
# lego200: lego at 200x200 (`--downscale 4`), CAPACITY_STEPS steps per run (default 2000),
# held-out PSNR on the first 10 test views. The preset as it is runs twice (seeds 0 and 1:
# how much two seeds differ), then each swept value once with seed 0 (`nerf bench --steps
# ... --sweep FIELD=VALUES`). Writes docs/capacity-benchmarks/PART.md (with its command, the
# machine, the commit and the date) and prints it. BENCH_WORK keeps the runs in a folder.
# CAPACITY_SWEEPS (FIELD=VALUES, space-separated) sweeps those instead of the full list and
# writes PART-FIELD.md, named by the first.
# lego800: the same sweep at 800x800 (full size), on the first 10 test views.
# fern: the same sweep on a real capture, fern (forward-facing, full size), scored on its
# first 6 held-out photos (every 8th: 3), with the density and pixel settings besides.
# lego200-10min: what looked promising, confirmed at the full budget: the preset's 10-minute
# run at 200x200 with each value of CAPACITY_CONFIRM (setting=values, the preset's first;
# default lr_decay_steps=10000,0: the learning rate's tenfold decay every 10,000 steps, or
# spread over the budget), scored on 25 views; written to PART-SETTING.md.
# lego800-grid: lego at 800x800 for 30 minutes with the hash grid every scene had before the
# grid was chosen from the cameras (finest 512, 2^17 entries), scored on 25 views; the grid
# the cameras choose (2048, 2^19) is the lego-800 part of docs/benchmarks.md (scripts/bench.sh).
# lab360-table: a contracted scene (lab360 at half size, the held-out photos of
# docs/benchmarks.md) for 10 minutes with the preset's 2^17 entries per level and with 2^19,
# each with its held-out curve during training.
source "$(dirname "$0")/common.sh"
ensure_packages "${BUILD_PACKAGES[@]}"
ensure_rust
bench_setup "lego"
steps="${CAPACITY_STEPS:-2000}"
parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(lego200)
mkdir -p docs/capacity-benchmarks

# The swept settings and their values (the preset's own value is the baseline row).
sweeps=(
    hash_log2_table_size=15,19
    hash_levels=8
    hash_finest_resolution=1024
    hash_features=4
    width=128
    depth=2
    colour_depth=1
    sh_degree=2,3
    cone=0.0078125
    occupancy_resolution=32,128
    rays_per_step=4096
)
[ -z "${CAPACITY_SWEEPS:-}" ] || read -r -a sweeps <<< "$CAPACITY_SWEEPS"

# bench NAME ARGS...: one `nerf bench` at equal steps of the part's scene into $work/NAME.
bench() {
    local name="$1"; shift
    "$nerf" bench --data "$data/$scene" --downscale "$downscale" --eval-views "$views" \
        --presets fast --steps "$steps" --out "$work/$part-$name" "$@" \
        > "$work/$part-$name.log" 2>&1 || { tail "$work/$part-$name.log" >&2; exit 1; }
}

for part in "${parts[@]}"; do
    case "$part" in
    lego200|lego800|fern)
        header="$(bench_machine)"
        page="$part${CAPACITY_SWEEPS:+-${sweeps[0]%%=*}}"
        command="${CAPACITY_SWEEPS:+CAPACITY_SWEEPS=\"$CAPACITY_SWEEPS\" }scripts/bench-capacity.sh $part"
        if [ "$part" = lego200 ]; then
            scene=lego downscale=4 views=10 title="lego 200x200" what="the first 10 test views"
        elif [ "$part" = lego800 ]; then
            scene=lego downscale=1 views=10 title="lego 800x800" what="the first 10 test views"
        else
            scene=llff_fern downscale=1 views=6 title="fern (forward-facing)"
            what="its held-out photos (every 8th: 3)"
            [ -n "${CAPACITY_SWEEPS:-}" ] || sweeps+=(density=exp pixel_jitter=true)
        fi
        bench seed0 --seed 0
        bench seed1 --seed 1
        tables=("$work/$part-seed0/bench.csv" "$work/$part-seed1/bench.csv")
        for sweep in "${sweeps[@]}"; do
            bench "${sweep%%=*}" --sweep "$sweep"
            tables+=("$work/$part-${sweep%%=*}/bench.csv")
        done
        {
            echo "# What each setting of \`fast\` buys: $title, equal steps"
            echo
            echo "$header"
            echo
            echo "Command: \`$command\`. Each row is \`nerf bench --data $scene --downscale $downscale --presets fast --steps $steps --eval-views $views --sweep FIELD=VALUE\` (the preset with one setting changed, seed 0), scored on $what; the first two rows are the preset as it is with seeds 0 and 1. Seconds per step are the training seconds over the steps (evaluations, checkpoints and plots not counted); the cost is against the seed-0 row. The two seeds' difference is the noise: a change smaller than it buys nothing measurable. A row whose value is already the preset's trains the preset's run again (the same PSNR): its cost shows how much the machine's speed drifted during the sweep."
            echo
            python3 - "$steps" "${tables[@]}" <<'PY'
import csv, sys
steps, paths = int(sys.argv[1]), sys.argv[2:]
rows = [r for p in paths for r in csv.DictReader(open(p))]
base = rows[0]
def sps(r): return float(r["minutes"]) * 60 / int(r["steps"])
print("| setting | PSNR (dB) | change (dB) | s/step | cost | samples/ray | peak RSS (MiB) |")
print("|---|---:|---:|---:|---:|---:|---:|")
for i, r in enumerate(rows):
    label = r["preset"].removeprefix("fast").strip() or "the preset, seed %d" % i
    d = float(r["heldout_psnr"]) - float(base["heldout_psnr"])
    print(f"| {label} | {float(r['heldout_psnr']):.2f} | {d:+.2f} | {sps(r):.3f} | {sps(r) / sps(base):.2f}x | {float(r['samples_per_ray']):.1f} | {float(r['peak_rss_mib']):.0f} |")
PY
        } > "docs/capacity-benchmarks/$page.md"
        cat "docs/capacity-benchmarks/$page.md"
        ;;
    lego200-10min)
        header="$(bench_machine)"
        confirm="${CAPACITY_CONFIRM:-lr_decay_steps=10000,0}"
        "$nerf" bench --data "$data/lego" --downscale 4 --eval-views 25 --presets fast \
            --minutes 10 --sweep "$confirm" --out "$work/confirm" > "$work/confirm.log" 2>&1 \
            || { tail "$work/confirm.log" >&2; exit 1; }
        {
            echo "# A setting confirmed at the full budget: lego 200x200, 10 minutes"
            echo
            echo "$header"
            echo
            echo "Command: \`scripts/bench-capacity.sh lego200-10min\` (CAPACITY_CONFIRM=$confirm): \`nerf bench --data lego --downscale 4 --presets fast --minutes 10 --eval-views 25 --sweep $confirm\`, the preset's value first; seed 0, the first 25 test views."
            echo
            sed -n '/^| preset/,$p' "$work/confirm/bench.md"
        } > "docs/capacity-benchmarks/$part-${confirm%%=*}.md"
        cat "docs/capacity-benchmarks/$part-${confirm%%=*}.md"
        ;;
    lego800-grid)
        header="$(bench_machine)"
        "$nerf" bench --data "$data/lego" --downscale 1 --eval-views 25 --presets fast \
            --minutes 30 --set hash_finest_resolution=512 --set hash_log2_table_size=17 \
            --out "$work/grid" > "$work/grid.log" 2>&1 || { tail "$work/grid.log" >&2; exit 1; }
        {
            echo "# lego 800x800, 30 minutes, with a fixed grid of 512 and 2^17 entries"
            echo
            echo "$header"
            echo
            echo "Command: \`scripts/bench-capacity.sh lego800-grid\`: \`nerf bench --data lego --downscale 1 --presets fast --minutes 30 --eval-views 25 --set hash_finest_resolution=512 --set hash_log2_table_size=17\`; seed 0, the first 25 test views. The same run with the grid chosen from the cameras (2048, 2^19) is the lego 800x800 section of [../benchmarks.md](../benchmarks.md)."
            echo
            sed -n '/^| preset/,$p' "$work/grid/bench.md"
            curve "$work/grid" 30
        } > "docs/capacity-benchmarks/$part.md"
        cat "docs/capacity-benchmarks/$part.md"
        ;;
    lab360-table)
        header="$(bench_machine)"
        "$nerf" bench --data "$data/colmap_lab360" --downscale 2 --eval-views 6 --presets fast \
            --minutes 10 --sweep hash_log2_table_size=17,19 --out "$work/table" \
            > "$work/table.log" 2>&1 || { tail "$work/table.log" >&2; exit 1; }
        {
            echo "# lab360 (a contracted scene), 10 minutes, with 2^17 and 2^19 entries per level"
            echo
            echo "$header"
            echo
            echo "Command: \`scripts/bench-capacity.sh lab360-table\`: \`nerf bench --data colmap_lab360 --downscale 2 --presets fast --minutes 10 --eval-views 6 --sweep hash_log2_table_size=17,19\` (the preset's 2^17 first; the finest level stays the preset's 512); seed 0, the held-out photos of [../benchmarks.md](../benchmarks.md)."
            echo
            sed -n '/^| preset/,$p' "$work/table/bench.md"
            curve "$work/table" 10
        } > "docs/capacity-benchmarks/$part.md"
        cat "docs/capacity-benchmarks/$part.md"
        ;;
    *) echo "error: unknown part $part (lego200 lego800 fern lego200-10min lego800-grid lab360-table)" >&2; exit 1 ;;
    esac
done
