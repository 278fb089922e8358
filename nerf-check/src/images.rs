//! Per-image measures from the pixels: sharpness (variance of the Laplacian), exposure (mean
//! linear luminance) and white balance (mean chromaticity).

use ndarray::Array3;

/// What one image's pixels say.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelStats {
    /// Variance of the 4-neighbour Laplacian of the grey image over the grey image's own
    /// variance: falls sharply with blur, and does not change with exposure or contrast.
    pub sharpness: f64,
    /// Mean linear luminance (sRGB decoded, Rec. 709 weights).
    pub luminance: f64,
    /// Mean `ln(R / G)` and `ln(B / G)` of the linear channel means: the white balance.
    pub chroma: [f64; 2],
}

pub(crate) fn srgb_to_linear(v: f32) -> f64 {
    let v = f64::from(v.clamp(0.0, 1.0));
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// The measures of an `H x W x 3` image in `[0, 1]` (sRGB-encoded, as decoded from the file).
pub fn pixel_stats(img: &Array3<f32>) -> PixelStats {
    let (h, w, _) = img.dim();
    let grey = |y: usize, x: usize| {
        0.2126 * f64::from(img[[y, x, 0]])
            + 0.7152 * f64::from(img[[y, x, 1]])
            + 0.0722 * f64::from(img[[y, x, 2]])
    };
    let (mut sum, mut sq, mut n) = (0.0, 0.0, 0usize);
    let (mut gsum, mut gsq) = (0.0, 0.0);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let l = grey(y - 1, x) + grey(y + 1, x) + grey(y, x - 1) + grey(y, x + 1)
                - 4.0 * grey(y, x);
            sum += l;
            sq += l * l;
            let g = grey(y, x);
            gsum += g;
            gsq += g * g;
            n += 1;
        }
    }
    let variance = |s: f64, q: f64| q / n as f64 - (s / n as f64).powi(2);
    let contrast = if n == 0 { 0.0 } else { variance(gsum, gsq) };
    let sharpness = if contrast > 1e-12 {
        variance(sum, sq) / contrast
    } else {
        0.0
    };
    let mut channel = [0.0f64; 3];
    for y in 0..h {
        for x in 0..w {
            for (c, acc) in channel.iter_mut().enumerate() {
                *acc += srgb_to_linear(img[[y, x, c]]);
            }
        }
    }
    let pixels = (h * w).max(1) as f64;
    let [r, g, b] = channel.map(|c| c / pixels);
    let tiny = 1e-6;
    PixelStats {
        sharpness,
        luminance: 0.2126 * r + 0.7152 * g + 0.0722 * b,
        chroma: [
            ((r + tiny) / (g + tiny)).ln(),
            ((b + tiny) / (g + tiny)).ln(),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(n: usize, scale: f32) -> Array3<f32> {
        Array3::from_shape_fn((n, n, 3), |(y, x, c)| {
            let v = if (x / 3 + y / 3) % 2 == 0 { 0.8 } else { 0.2 };
            v * scale * if c == 2 { 0.9 } else { 1.0 }
        })
    }

    #[test]
    fn blur_lowers_sharpness_and_darkening_lowers_luminance() {
        let sharp = checker(48, 1.0);
        // A 3x3 box blur, twice.
        let blur = |img: &Array3<f32>| {
            Array3::from_shape_fn(img.dim(), |(y, x, c)| {
                let mut s = 0.0;
                for dy in 0..3 {
                    for dx in 0..3 {
                        let (yy, xx) = (
                            (y + dy).saturating_sub(1).min(47),
                            (x + dx).saturating_sub(1).min(47),
                        );
                        s += img[[yy, xx, c]];
                    }
                }
                s / 9.0
            })
        };
        let blurred = blur(&blur(&sharp));
        let (a, b) = (pixel_stats(&sharp), pixel_stats(&blurred));
        assert!(b.sharpness < 0.5 * a.sharpness, "{a:?} {b:?}");
        let dark = pixel_stats(&checker(48, 0.5));
        // Darker is not blurrier.
        assert!(
            (dark.sharpness / a.sharpness - 1.0).abs() < 1e-9,
            "{dark:?} {a:?}"
        );
        // Half the sRGB value is a bit over 2 stops darker in linear light.
        let stops = (dark.luminance / a.luminance).log2();
        assert!((-2.4..-2.0).contains(&stops), "{stops}");
        // Blue at 0.9 of the others: ln(B / G) < 0, R = G.
        assert!(
            a.chroma[0].abs() < 1e-9 && a.chroma[1] < -0.1,
            "{:?}",
            a.chroma
        );
        // A flat image has no Laplacian.
        assert_eq!(
            pixel_stats(&Array3::from_elem((8, 8, 3), 0.5)).sharpness,
            0.0
        );
    }
}
