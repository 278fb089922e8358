#!/usr/bin/env bash
# The numbers of docs/benchmarks.md (and of the README, which quotes them).
#
#   scripts/bench.sh [PART...]
#
# Parts: demo lego-100 lego-200 lego-800 fern lab360 clubroom statue (default: all, about
# two hours on 2 cores); `page` only rewrites the page's head. Each part trains and evaluates
# with the release `nerf` binary, then replaces its own section of docs/benchmarks.md (marked <!-- part: NAME -->) with its table,
# the exact command, the machine, the commit and the date; the other sections are kept, so
# a long sitting can be split into parts. BENCH_WORK keeps the runs in a folder.
source "$(dirname "$0")/common.sh"
ensure_packages "${BUILD_PACKAGES[@]}" "${PLOT_PACKAGES[@]}" time
ensure_rust
bench_setup ""
page=docs/benchmarks.md
all=(demo lego-100 lego-200 lego-800 fern lab360 clubroom statue)
parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=("${all[@]}")

need() { [ -d "$data/$1" ] || { echo "error: $data/$1 is missing (set NERF_DATA to the data folder)" >&2; exit 1; }; }

head="# Benchmarks

What nerf-rs reaches on a plain CPU, and how fast. Every table below was written by
\`scripts/bench.sh PART\` with the command, the machine, the commit and the date above it;
\`scripts/bench.sh\` alone runs every part (about two hours on 2 cores). Budgets count training
steps only (\`--minutes\`); loading, evaluations and checkpoints come on top. Held-out views are
the test split for lego and every 8th photo of a capture (the first 6 of them, so 3 for
fern and the statue). Machines differ and a shared machine's speed varies from hour to
hour: compare numbers within one table. For scale: the original NeRF reports 32.54 dB on lego
at 800x800 after about a day on a V100 GPU.

Other pages made the same way: [process-benchmarks/](process-benchmarks/) (\`nerf process\`,
\`scripts/bench-process.sh\`), [view-benchmarks/](view-benchmarks/) (\`nerf view\`,
\`scripts/bench-view.sh\`) and [capacity-benchmarks/](capacity-benchmarks/) (what each setting
of \`fast\` buys, \`scripts/bench-capacity.sh\`)."

# section NAME FILE: puts FILE as NAME's section of the page, in the order of $all.
section() {
    python3 - "$page" "$1" "$2" "$head" "${all[@]}" <<'PY'
import re, sys
page, name, body, head, order = sys.argv[1], sys.argv[2], open(sys.argv[3]).read().strip(), sys.argv[4], sys.argv[5:]
try:
    text = open(page).read()
except FileNotFoundError:
    text = ""
parts = dict(re.findall(r"<!-- part: (\S+) -->\n(.*?)\n<!-- end: \1 -->", text, re.S))
parts[name] = body
out = head + "\n"
for n in order:
    if n in parts:
        out += f"\n<!-- part: {n} -->\n{parts[n]}\n<!-- end: {n} -->\n"
open(page + ".tmp", "w").write(out)
PY
    mv "$page.tmp" "$page"
}

# bench_part NAME TITLE DATA DOWNSCALE MINUTES VIEWS PRESETS: a `nerf bench` table as a section.
bench_part() {
    local name="$1" title="$2" set="$3" downscale="$4" minutes="$5" views="$6" presets="$7"
    need "$set"
    local machine; machine="$(bench_machine)"
    local out="$work/$name"
    rm -rf "$out"
    "$nerf" bench --data "$data/$set" --presets "$presets" --minutes "$minutes" \
        --downscale "$downscale" --eval-views "$views" --out "$out" > "$out.log" 2>&1 \
        || { tail "$out.log" >&2; exit 1; }
    {
        echo "## $title"
        echo
        echo "$machine"
        echo
        echo "Command: \`nerf bench --data DATA/$set --presets $presets --minutes $minutes --downscale $downscale --eval-views $views\` (\`scripts/bench.sh $name\`): \`nerf train\` for $minutes minutes of training steps from seed 0, then \`nerf eval --run RUN --limit $views\` (the first $views held-out views; photos get their neighbours' appearance codes). Peak RSS is the larger of training and evaluation."
        echo
        sed -n '/^| preset/,$p' "$out/bench.md"
        curve "$out" "$minutes"
    } > "$work/$name.md"
    section "$name" "$work/$name.md"
}

demo_part() {
    local machine; machine="$(bench_machine)"
    local out="$work/demo"
    rm -rf "$out"
    /usr/bin/time -f '%e %M' -o "$out.time" "$nerf" demo --out "$out" > "$out.log" 2>&1 \
        || { tail "$out.log" >&2; exit 1; }
    python3 - "$out" "$machine" > "$work/demo.md" <<'PY'
import json, sys
out, machine = sys.argv[1], sys.argv[2]
train = json.load(open(f"{out}/run/train.json"))
metrics = json.load(open(f"{out}/run/eval/metrics.json"))
wall, rss_kib = open(f"{out}.time").read().split()
print("## The demo\n")
print(machine + "\n")
print("Command: `nerf demo` (`scripts/bench.sh demo`): the procedural scene (60 training and 10 held-out 64x64 views), the `fast` preset for 2 minutes of training steps, the held-out evaluation and a 360-degree orbit.\n")
print("| steps | training s | held-out PSNR (dB) | SSIM | render s/view | whole command s | peak RSS (MiB) |")
print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
print(f"| {train['steps']} | {train['seconds']:.0f} | {metrics['mean_psnr']:.2f} | {metrics['mean_ssim']:.3f} | {metrics['seconds_per_image']:.2f} | {float(wall):.0f} | {int(rss_kib) / 1024:.0f} |")
PY
    section demo "$work/demo.md"
}

for part in "${parts[@]}"; do
    echo "bench: $part" >&2
    case "$part" in
    demo) demo_part ;;
    page) # the page's head rewritten, every section kept
        echo > "$work/empty.md"; section page "$work/empty.md" ;;
    lego-100) bench_part lego-100 "lego 100x100, 2 minutes" lego 8 2 25 tiny,fast ;;
    lego-200) bench_part lego-200 "lego 200x200, 10 minutes" lego 4 10 25 fast ;;
    lego-800) bench_part lego-800 "lego 800x800, 30 minutes" lego 1 30 25 fast ;;
    fern) bench_part fern "fern (forward-facing), 10 minutes" llff_fern 1 10 6 fast ;;
    lab360) bench_part lab360 "lab360 (an unbounded orbit), 10 minutes" colmap_lab360 2 10 6 fast ;;
    clubroom) bench_part clubroom "clubroom (inside-out), 10 minutes" colmap_clubroom 2 10 6 fast ;;
    statue) bench_part statue "statue (23 photos), 10 minutes" colmap_statue 4 10 6 fast ;;
    *) echo "error: unknown part $part (${all[*]})" >&2; exit 1 ;;
    esac
done
cat "$page"
