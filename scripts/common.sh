# Shared helpers for the set-up scripts. Source it; do not run it.
set -euo pipefail

# ensure_packages PKG...: install the Debian packages that are missing when running as root,
# otherwise print the exact apt-get line and stop.
ensure_packages() {
    if ! command -v dpkg-query >/dev/null 2>&1; then
        echo "note: not a Debian system; make sure these are installed: $*" >&2
        return 0
    fi
    local missing=() p
    for p in "$@"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
    done
    [ ${#missing[@]} -eq 0 ] && return 0
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "installing system packages: ${missing[*]}" >&2
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
    else
        echo "error: missing system packages: ${missing[*]}" >&2
        echo "install them with:  sudo apt-get install -y ${missing[*]}" >&2
        exit 1
    fi
}

# ensure_rust COMPONENT...: check for cargo and add missing rustup components (rustfmt, clippy).
ensure_rust() {
    if ! command -v cargo >/dev/null 2>&1; then
        echo "error: cargo not found: install a Rust toolchain (https://rustup.rs) first" >&2
        exit 1
    fi
    local c
    for c in "$@"; do
        if ! cargo "${c/rustfmt/fmt}" --version >/dev/null 2>&1; then
            if command -v rustup >/dev/null 2>&1; then
                rustup component add "$c"
            else
                echo "error: cargo $c is missing and rustup is not available to add it" >&2
                exit 1
            fi
        fi
    done
}

# ensure_trimesh: python3's trimesh (and numpy), from PyPI when missing and pip is there; a
# note otherwise (the tests that read files with it skip outside CI).
ensure_trimesh() {
    if ! command -v python3 >/dev/null 2>&1; then
        ensure_packages python3 python3-pip
    fi
    python3 -c "import trimesh" 2>/dev/null && return 0
    echo "installing python3's trimesh (the independent mesh reader)" >&2
    python3 -m pip install --quiet trimesh 2>/dev/null \
        || python3 -m pip install --quiet --break-system-packages trimesh \
        || echo "note: could not install trimesh: the independent mesh reader test will skip" >&2
}

# ensure_selenium: python3's selenium, which drives Debian's chromium through its
# chromedriver in the browser test of `nerf view` (selenium downloads nothing when both paths
# are given).
ensure_selenium() {
    python3 -c "import selenium" 2>/dev/null && return 0
    echo "installing python3's selenium (the browser test of nerf view)" >&2
    python3 -m pip install --quiet selenium 2>/dev/null \
        || python3 -m pip install --quiet --break-system-packages selenium \
        || echo "note: could not install selenium: the browser test will skip" >&2
}

# The system packages every build needs: a C toolchain (the linker, and `cc` for build scripts).
BUILD_PACKAGES=(gcc libc6-dev)
# The font the plots' labels are drawn with.
PLOT_PACKAGES=(fonts-dejavu-core)
# What `nerf explore`'s window opens at run time (minifb loads them with dlopen, so the build
# does not need them and a missing one only shows when the window opens).
WINDOW_PACKAGES=(libx11-6 libxcursor1)

cd "$(dirname "${BASH_SOURCE[0]}")/.."

# bench_machine: one line naming the machine, the commit (and whether the build has changes
# beside docs/ and Markdown files), the date and the load average, for the pages the benchmark scripts write.
bench_machine() {
    echo "Machine: $(lscpu | sed -n 's/^Model name: *//p' | head -1), $(nproc) cores, $(free -g | awk '/^Mem:/ {print $2}') GiB;" \
        "commit $(git rev-parse --short HEAD)$(git diff --quiet -- . ':!docs' ':!*.md' || echo ' (with uncommitted changes)'), $(date -u +%Y-%m-%d); load average before: $(cut -d' ' -f1-3 /proc/loadavg)."
}

# bench_setup FOLDER: for the benchmark scripts, the data folder ($NERF_DATA, else
# ../shared/data; it must hold FOLDER), the release `nerf` built, and a folder for the runs
# (BENCH_WORK, else a new one): sets $data, $nerf and $work.
bench_setup() {
    data="${NERF_DATA:-$(pwd)/../shared/data}"
    [ -d "$data/$1" ] || { echo "error: $data/$1 is missing (set NERF_DATA to the data folder)" >&2; exit 1; }
    cargo build --release -q -p nerf-cli
    nerf="$(pwd)/target/release/nerf"
    work="${BENCH_WORK:-$(mktemp -d)}"
    mkdir -p "$work"
}

# curve OUT MINUTES: for budgets of 10 minutes or more, the held-out PSNR the run's own
# evaluation during training logged (log.csv) at 1, 2, 5, 10, 20 and 30 minutes of training
# steps: one run's curve, not separate runs with those budgets (a budget's last steps anneal
# the learning rate, so a run with a shorter budget scores differently at its end).
curve() {
    [ "$2" -ge 10 ] || return 0
    python3 - "$1" "$2" <<'PY'
import csv, glob, re, sys
out, minutes = sys.argv[1], int(sys.argv[2])
for log in sorted(glob.glob(f"{out}/*/log.csv")):
    rows = [r for r in csv.DictReader(open(log)) if r["heldout_psnr"]]
    marks = [m for m in (1, 2, 5, 10, 20, 30) if m <= minutes]
    cells = []
    for m in marks:
        before = [r for r in rows if float(r["seconds"]) <= m * 60]
        cells.append(f"{float(before[-1]['heldout_psnr']):.2f}" if before else "-")
    run = log.split("/")[-2]
    config = open(log.replace("log.csv", "config.toml")).read()
    views = re.search(r"^eval_views *= *(\d+)", config, re.M).group(1)
    print(f"\nHeld-out PSNR (dB) during training ({run}: the training's own evaluation of {views} held-out"
          " views on a grid of at most 256x256 of their pixels, logged in log.csv), by minutes of"
          " training steps; one run's curve, not runs with those budgets:\n")
    print("| minutes | " + " | ".join(str(m) for m in marks) + " |")
    print("| ---: | " + " | ".join("---:" for _ in marks) + " |")
    print("| PSNR | " + " | ".join(cells) + " |")
PY
}
