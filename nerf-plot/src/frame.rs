//! A rendered view in a window's pixel buffer (0RGB), and a status line drawn over it.

use ndarray::Array3;
use plotters::prelude::*;

use crate::{PlotError, err};

/// An RGB image in `[0, 1]` as 0RGB pixels, nearest-neighbour scaled to `w x h`, into `out`
/// (`w * h` pixels).
pub fn to_0rgb(rgb: &Array3<f32>, w: usize, h: usize, out: &mut [u32]) {
    let (ih, iw, _) = rgb.dim();
    if ih == 0 || iw == 0 {
        return;
    }
    for y in 0..h {
        let sy = (y * ih / h).min(ih - 1);
        for x in 0..w {
            let sx = (x * iw / w).min(iw - 1);
            let c = |k: usize| (rgb[[sy, sx, k]].clamp(0.0, 1.0) * 255.0).round() as u32;
            out[y * w + x] = (c(0) << 16) | (c(1) << 8) | c(2);
        }
    }
}

/// Draws `text` in white on a dark band over the top 18 rows of the 0RGB `buffer` (`w x h`).
///
/// # Errors
/// [`PlotError::NoFont`], or drawing.
pub fn status_line(buffer: &mut [u32], w: usize, h: usize, text: &str) -> Result<(), PlotError> {
    crate::ensure_font()?;
    let band = 18.min(h);
    let mut rgb = vec![0u8; w * band * 3];
    {
        let root =
            BitMapBackend::with_buffer(&mut rgb, (w as u32, band as u32)).into_drawing_area();
        root.fill(&BLACK.mix(0.85)).map_err(err)?;
        root.draw(&Text::new(
            text.to_owned(),
            (4, 2),
            ("sans-serif", 13).into_font().color(&WHITE),
        ))
        .map_err(err)?;
        root.present().map_err(err)?;
    }
    for (i, px) in buffer[..w * band].iter_mut().enumerate() {
        let (r, g, b) = (rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]);
        *px = (u32::from(r) << 16) | (u32::from(g) << 8) | u32::from(b);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_are_scaled_nearest_and_packed_as_0rgb() {
        let mut img = Array3::zeros((1, 2, 3));
        img[[0, 0, 0]] = 1.0;
        img[[0, 1, 2]] = 2.0; // clamped
        let mut out = vec![0; 4 * 2];
        to_0rgb(&img, 4, 2, &mut out);
        assert_eq!(out, [0xFF0000, 0xFF0000, 0x0000FF, 0x0000FF].repeat(2));
    }

    #[test]
    fn the_status_line_covers_only_the_top_band() {
        if crate::ensure_font().is_err() {
            eprintln!("skipped: no system font for plot labels");
            return;
        }
        let (w, h) = (120, 40);
        let mut buffer = vec![0x00FF00; w * h];
        status_line(&mut buffer, w, h, "12.0 fps").unwrap();
        assert!(buffer[..w * 18].iter().all(|&p| p != 0x00FF00));
        assert!(buffer[w * 18..].iter().all(|&p| p == 0x00FF00));
        assert!(
            buffer[..w * 18].iter().any(|&p| p > 0x808080),
            "no text drawn"
        );
    }
}
