#!/usr/bin/env python3
"""Makes the image pairs of nerf-metrics/tests/data and their expected MSE, PSNR and SSIM with
scikit-image (the reference nerf-metrics must match within 1e-4).

Rerun (needs numpy, pillow and scikit-image, e.g. `pip install scikit-image pillow`):
    python3 scripts/ssim_reference.py
It rewrites nerf-metrics/tests/data/*.png and expected.json; the pairs are seeded, so the
output only changes when scikit-image does. The versions used are recorded in expected.json.
"""
import json
import pathlib

import numpy as np
import PIL
import skimage
from PIL import Image
from skimage.metrics import mean_squared_error, peak_signal_noise_ratio, structural_similarity

OUT = pathlib.Path(__file__).resolve().parent.parent / "nerf-metrics" / "tests" / "data"


def smooth(rng, h, w):
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    img = np.stack([np.sin(6 * x + 1), np.cos(5 * y), np.sin(3 * (x + y))], axis=-1) * 0.4 + 0.5
    return img + 0.02 * rng.standard_normal((h, w, 3))


def pairs():
    rng = np.random.default_rng(2024)
    noise = rng.random((32, 32, 3))
    yield "noise", noise, np.clip(noise + 0.1 * rng.standard_normal(noise.shape), 0, 1)
    a = smooth(rng, 40, 48)
    yield "smooth_shifted", a, np.roll(a, 2, axis=1)
    b = smooth(rng, 37, 29)
    yield "smooth_noisy", b, np.clip(b + 0.05 * rng.standard_normal(b.shape), 0, 1)
    checker = ((np.indices((11, 11)).sum(axis=0) % 2)[..., None] * np.ones(3)).astype(float)
    yield "checker_min_size", checker, np.clip(checker * 0.8 + 0.1, 0, 1)
    yield "constant_pair", np.full((16, 16, 3), 0.2), np.full((16, 16, 3), 0.7)
    yield "identical", b, b


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    expected = {
        "generator": "scripts/ssim_reference.py",
        "scikit_image": skimage.__version__,
        "numpy": np.__version__,
        "pillow": PIL.__version__,
        "call": "structural_similarity(a, b, gaussian_weights=True, sigma=1.5, "
        "use_sample_covariance=False, data_range=1.0, channel_axis=-1)",
        "pairs": [],
    }
    for name, a, b in pairs():
        files = []
        loaded = []
        for tag, img in (("a", a), ("b", b)):
            path = OUT / f"{name}_{tag}.png"
            Image.fromarray(np.round(np.clip(img, 0, 1) * 255).astype(np.uint8)).save(path)
            files.append(path.name)
            # What the test reads back: 8-bit values / 255.
            loaded.append(np.asarray(Image.open(path), dtype=np.float64) / 255.0)
        a8, b8 = loaded
        ssim = structural_similarity(
            a8, b8, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
            data_range=1.0, channel_axis=-1)
        mse = mean_squared_error(a8, b8)
        psnr = peak_signal_noise_ratio(a8, b8, data_range=1.0) if mse > 0 else None
        expected["pairs"].append(
            {"name": name, "a": files[0], "b": files[1], "mse": mse, "psnr": psnr, "ssim": float(ssim)})
    (OUT / "expected.json").write_text(json.dumps(expected, indent=2) + "\n")
    for p in expected["pairs"]:
        print(f"{p['name']}: ssim {p['ssim']:.6f} psnr {p['psnr']}")


if __name__ == "__main__":
    main()
