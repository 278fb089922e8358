#!/usr/bin/env bash
# The matrix-product backend comparison behind the choice in README "Matrix products".
# Installs Debian's OpenBLAS and BLIS (only loaded by this bench), then runs the bench twice:
# once with OpenBLAS's own CPU detection, once forcing its SkylakeX kernels.
source "$(dirname "$0")/common.sh"
ensure_packages "${BUILD_PACKAGES[@]}" libopenblas-dev libblis-dev
ensure_rust
cargo bench -p nerf-mlp --bench gemm
OPENBLAS_CORETYPE=SkylakeX cargo bench -p nerf-mlp --bench gemm -- openblas
