#!/usr/bin/env bash
# The main job: `nerf demo` builds the procedural scene, trains the quickest preset for about
# 2 minutes, evaluates the held-out views and renders an orbit GIF, all under ./nerf-demo.
# Extra arguments go to `nerf demo` (e.g. --minutes 1, --out DIR).
source "$(dirname "$0")/common.sh"
ensure_packages "${BUILD_PACKAGES[@]}" "${PLOT_PACKAGES[@]}"
ensure_rust
cargo build --release -p nerf-cli
./target/release/nerf demo "$@"
