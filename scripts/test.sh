#!/usr/bin/env bash
# The whole test suite: formatting, lints (warnings are errors), every test and doctest, and
# the docs build without warnings.
source "$(dirname "$0")/common.sh"
# xvfb and xdotool: the real-window test of `nerf explore`; ffmpeg: the MP4 test; colmap (with
# ffmpeg): the `nerf process` tests; chromium and chromium-driver (with selenium): the browser
# test of `nerf view`; python3 with
# trimesh: the independent reader of our PLY/OBJ files (each skips without them outside CI).
# The window itself loads libX11 and libXcursor at run time (WINDOW_PACKAGES).
ensure_packages "${BUILD_PACKAGES[@]}" "${PLOT_PACKAGES[@]}" xvfb xdotool ffmpeg colmap \
    chromium chromium-driver "${WINDOW_PACKAGES[@]}"
ensure_trimesh
ensure_selenium
ensure_rust rustfmt clippy
set -x
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps
