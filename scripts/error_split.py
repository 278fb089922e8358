#!/usr/bin/env python3
"""Where a run's held-out error lies: colour against detail (an oracle, not a protocol).

Reads the side-by-side images `nerf eval` writes (render | truth | error, one PNG per view,
decoded with ImageMagick's `convert`) and prints, per view and on average, the PSNR of
- the render as it is;
- the render after the best gain and offset per channel (least squares against the photo:
  what a perfect guess of the view's exposure and white balance could give);
- render and photo both blurred by a Gaussian of SIGMA pixels (the error left at coarse
  scale), and both of those together.

Usage: python3 scripts/error_split.py RUN/eval [--sigma 4]
"""
import argparse
import glob
import subprocess
import sys

import numpy as np


def load(path):
    ppm = subprocess.run(["convert", path, "ppm:-"], capture_output=True, check=True).stdout
    magic, size, _maxval, pixels = ppm.split(b"\n", 3)
    assert magic == b"P6", path
    w, h = map(int, size.split())
    return np.frombuffer(pixels, np.uint8).reshape(h, w, 3).astype(np.float64) / 255


def psnr(a, b):
    return -10 * np.log10(((a - b) ** 2).mean())


def blur(x, sigma):
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    for axis in (0, 1):
        x = np.apply_along_axis(lambda v: np.convolve(np.pad(v, r, mode="edge"), k, "valid"), axis, x)
    return x


def affine(render, truth):
    out = np.empty_like(render)
    for c in range(3):
        a = np.stack([render[..., c].ravel(), np.ones(render[..., c].size)], 1)
        gain_offset = np.linalg.lstsq(a, truth[..., c].ravel(), rcond=None)[0]
        out[..., c] = (a @ gain_offset).reshape(render[..., c].shape)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("eval_dir")
    p.add_argument("--sigma", type=float, default=4.0)
    args = p.parse_args()
    paths = sorted(glob.glob(args.eval_dir + "/*.png"))
    if not paths:
        sys.exit(f"{args.eval_dir}: no side-by-side PNGs (run nerf eval first)")
    rows = []
    print(f"{'view':16s} {'as is':>7s} {'colour':>7s} {'blur':>7s} {'both':>7s}")
    for path in paths:
        im = load(path)
        w = im.shape[1] // 3
        render, truth = im[:, :w], im[:, w : 2 * w]
        fitted = affine(render, truth)
        s = args.sigma
        row = (psnr(render, truth), psnr(fitted, truth), psnr(blur(render, s), blur(truth, s)), psnr(blur(fitted, s), blur(truth, s)))
        rows.append(row)
        print(f"{path.split('/')[-1]:16s} " + " ".join(f"{v:7.2f}" for v in row))
    print(f"{'mean':16s} " + " ".join(f"{v:7.2f}" for v in np.mean(rows, 0)))


if __name__ == "__main__":
    main()
