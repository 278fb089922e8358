#!/usr/bin/env bash
# The viewer's speed, measured as a page sees it, and what `nerf train --view` costs the trainer.
#
#   scripts/bench-view.sh [PART...]     (parts: speed slowdown; default both)
#
# speed: trains lego at 200x200 and the clubroom (3 minutes each, or reuses them with
# BENCH_REUSE=1 and BENCH_WORK), serves each with `nerf view`, and measures with
# nerf-view's example client: the full-size still's render time, the time from a camera move
# to its first frame, and preview frames per second during a 60 Hz drag.
# slowdown: the same lego 100x100 run of 600 steps without --view, with --view and no page,
# with a page open and idle, and with a page dragging all the time; twice each, interleaved.
# Writes docs/view-benchmarks/PART.md (each with its command, the machine, the commit and the
# date) and prints it.
source "$(dirname "$0")/common.sh"
ensure_packages "${BUILD_PACKAGES[@]}"
ensure_rust
bench_setup lego
cargo build --release -q -p nerf-view --example view_bench
client="$(pwd)/target/release/examples/view_bench"
parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(speed slowdown)
mkdir -p docs/view-benchmarks

trained() { # trained RUN ARGS...: a run, reused with BENCH_REUSE=1
    local run="$1"; shift
    if [ -z "${BENCH_REUSE:-}" ] || [ ! -f "$run/checkpoint.npz" ]; then
        rm -rf "$run"
        "$nerf" train --out "$run" "$@" > "$run.log" 2>&1 || { tail "$run.log" >&2; exit 1; }
    fi
}

# serve RUN: starts `nerf view` on a free port; sets $url (ws://...) and $pid.
serve() {
    "$nerf" view --run "$1" --port 0 > "$work/view.out" 2>&1 &
    pid=$!
    for _ in $(seq 600); do
        url=$(sed -n 's|^nerf view: open http://\(.*\)/$|ws://\1/ws|p' "$work/view.out")
        [ -n "$url" ] && return 0
        kill -0 "$pid" 2>/dev/null || { cat "$work/view.out" >&2; exit 1; }
        sleep 0.1
    done
    echo "error: nerf view did not start" >&2; exit 1
}

speed_row() { # speed_row NAME RUN
    serve "$2"
    local json; json=$("$client" "$url" --moves 20 --drag 5)
    kill -INT "$pid"; wait "$pid" || true
    python3 - "$1" "$json" <<'PY'
import json, sys
n, j = sys.argv[1], json.loads(sys.argv[2])
print(f"| {n} | {j['still_size']} | {j['still_render_ms_median']:.0f} | {j['preview_size']} | {j['preview_render_ms_median']:.0f} | "
      f"**{j['preview_fps']:.1f}** | **{j['move_to_frame_ms_median']:.0f}** (max {j['move_to_frame_ms_max']:.0f}) |")
PY
}

slowdown_run() { # slowdown_run NAME ARGS... ; prints "NAME WALL TRAIN_SECONDS"
    local name="$1"; shift
    local run="$work/slow_$name" t0 t1
    rm -rf "$run"
    t0=$(date +%s.%N)
    case "$name" in
    plain) "$nerf" train --data "$data/lego" --downscale 8 --steps 600 --out "$run" > "$run.log" 2>&1 ;;
    *)
        "$nerf" train --data "$data/lego" --downscale 8 --steps 600 --out "$run" --view --view-port 0 > "$run.log" 2>&1 &
        local tp=$! u=""
        for _ in $(seq 600); do
            u=$(sed -n 's|^nerf view: open http://\(.*\)/$|ws://\1/ws|p' "$run.log"); [ -n "$u" ] && break; sleep 0.1
        done
        case "$name" in
        idle) "$client" "$u" --hold 100000 > "$run.page" 2>&1 & ;;
        drag) "$client" "$u" --hold 100000 --drag-all > "$run.page" 2>&1 & ;;
        esac
        local cp=$!
        wait "$tp"
        [ "$name" = nopage ] || { kill "$cp" 2>/dev/null || true; wait "$cp" 2>/dev/null || true; }
        ;;
    esac
    t1=$(date +%s.%N)
    python3 -c "import json,sys; print(sys.argv[1], float(sys.argv[3]) - float(sys.argv[2]), json.load(open(sys.argv[4]))['seconds'])" \
        "$name" "$t0" "$t1" "$run/train.json"
}

for part in "${parts[@]}"; do
    {
    case "$part" in
    speed)
        trained "$work/lego200" --data "$data/lego" --downscale 4 --minutes 3
        trained "$work/clubroom" --data "$data/colmap_clubroom" --minutes 3
        echo "# nerf view: frames as a page sees them"
        echo; bench_machine; echo
        echo "Command: \`scripts/bench-view.sh speed\`. Runs trained for 3 minutes (\`nerf train --data DATA --minutes 3\`, lego with \`--downscale 4\`), served by \`nerf view --run RUN\`; the client (\`cargo run --release -p nerf-view --example view_bench -- URL\`) makes 20 single moves from a camera standing still, then drags for 5 s at 60 moves per second. Previews are a quarter of the frame's size on each side, or smaller where one would take more than about 150 ms; the still is the full frame, sent when the camera stands still for 120 ms."
        echo
        echo "| run | still (full size) | still render ms, median | preview | preview render ms, median | preview frames/s while dragging | move to its first frame, ms, median |"
        echo "|---|---|---|---|---|---|---|"
        speed_row "lego 200x200" "$work/lego200"
        speed_row "clubroom" "$work/clubroom"
        echo
        ;;
    slowdown)
        echo "# nerf view: what \`nerf train --view\` costs the trainer"
        echo; bench_machine; echo
        echo "Command: \`scripts/bench-view.sh slowdown\`. \`nerf train --data lego --downscale 8 --steps 600\` (100x100, the fast preset) four ways, twice each, interleaved; wall seconds of the whole command and the trainer's own seconds; the median of the two, and the change against no --view. With a page open the trainer hands it a copy of the model every 3 s; the page renders on one thread of its own, previews only, at most 10 frames per second."
        echo
        rows=$(for round in 1 2; do for v in plain nopage idle drag; do slowdown_run "$v"; done; done)
        python3 - "$rows" <<'PY'
import sys, statistics
rows = [l.split() for l in sys.argv[1].strip().splitlines()]
by = {}
for name, wall, train in rows:
    by.setdefault(name, []).append((float(wall), float(train)))
names = {"plain": "no --view", "nopage": "--view, no page open", "idle": "--view, one page open (idle)", "drag": "--view, one page dragging all the time"}
base = statistics.median(w for w, _ in by["plain"])
print("| run | wall s (each) | wall s, median | trainer s, median | wall change |")
print("|---|---|---|---|---|")
for k in ["plain", "nopage", "idle", "drag"]:
    w = statistics.median(x for x, _ in by[k]); t = statistics.median(y for _, y in by[k])
    each = ", ".join(f"{x:.1f}" for x, _ in by[k])
    print(f"| {names[k]} | {each} | {w:.1f} | {t:.1f} | **{100 * (w / base - 1):+.1f} %** |")
PY
        echo
        ;;
    *) echo "unknown part $part (speed slowdown)" >&2; exit 2 ;;
    esac
    } > "$work/$part.md"
    cp "$work/$part.md" "docs/view-benchmarks/$part.md"
    cat "docs/view-benchmarks/$part.md"
done
