#!/usr/bin/env bash
# The main job. Until the demo scene lands (issue "train, evaluate, render") this builds the
# `nerf` command line tool and shows what it can do.
source "$(dirname "$0")/common.sh"
ensure_packages "${BUILD_PACKAGES[@]}"
ensure_rust
cargo build --release -p nerf-cli
./target/release/nerf --help
./target/release/nerf info
