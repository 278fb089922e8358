//! Plots of a run and its data, drawn with plotters into memory and written atomically:
//! the training curves (`curve.png`), the cameras of a dataset (`poses.png` or SVG), the
//! capture check (`check.png`) and the speed/accuracy trade of `nerf bench` (`bench.png`).
//!
//! Labels need a TrueType font: the one [`prefer_font`] names, else the first of the common
//! system fonts found ([`FONTS`]).
#![deny(missing_docs)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;

mod bench;
mod check;
mod curves;
mod frame;
mod poses;

pub use bench::bench_plot;
pub use check::check_plot;
pub use curves::training_curves;
pub use frame::{status_line, to_0rgb};
pub use poses::{Cameras, poses_plot};

/// What went wrong drawing or writing a plot.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// No font for the labels.
    #[error(
        "no font for plot labels: install Debian's fonts-dejavu-core, or set NERF_FONT to a .ttf file (tried {0})"
    )]
    NoFont(String),
    /// Drawing failed.
    #[error("plot: {0}")]
    Draw(String),
    /// The picture cannot be written.
    #[error("{path}: cannot write: {cause}")]
    File {
        /// The picture.
        path: PathBuf,
        /// What happened.
        cause: String,
    },
}

pub(crate) fn err<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// Font files tried in turn (Debian's fonts-dejavu-core first).
pub const FONTS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
];

static PREFERRED: OnceLock<Option<PathBuf>> = OnceLock::new();

/// Tries `font` (a .ttf file) before [`FONTS`]; only the first call counts, and only before
/// the first plot.
pub fn prefer_font(font: Option<PathBuf>) {
    let _ = PREFERRED.set(font);
}

/// Registers a font as plotters' "sans-serif" (once).
///
/// # Errors
/// [`PlotError::NoFont`] when none of the candidates reads.
pub fn ensure_font() -> Result<(), PlotError> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    let r = FONT.get_or_init(|| {
        let preferred = PREFERRED.get().cloned().flatten();
        let candidates = preferred.into_iter().chain(FONTS.iter().map(PathBuf::from));
        for path in candidates {
            if let Ok(bytes) = std::fs::read(&path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
        }
        Err(FONTS.join(", "))
    });
    r.clone().map_err(PlotError::NoFont)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), PlotError> {
    nerf_fs::write_bytes(path, bytes).map_err(|e| PlotError::File {
        path: path.to_path_buf(),
        cause: e.to_string(),
    })
}

/// Draws into an RGB buffer of `w x h` and writes it to `path` as PNG, atomically.
///
/// # Errors
/// [`PlotError`]: no font, drawing, or writing.
pub fn png<F>(path: &Path, (w, h): (u32, u32), draw: F) -> Result<(), PlotError>
where
    F: FnOnce(DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), PlotError>,
{
    ensure_font()?;
    let mut buffer = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        draw(root.clone())?;
        root.present().map_err(err)?;
    }
    let img = image::RgbImage::from_raw(w, h, buffer).ok_or_else(|| err("plot buffer size"))?;
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| err(format!("{}: cannot encode: {e}", path.display())))?;
    write(path, bytes.get_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: u64, loss: f64, heldout: Option<f64>) -> nerf_train::LogRow {
        nerf_train::LogRow {
            step,
            seconds: step as f64 * 0.5,
            loss,
            train_psnr: -10.0 * loss.log10(),
            heldout_psnr: heldout,
            learning_rate: 1e-2,
            restart: 0,
            samples_per_ray: 12.0,
        }
    }

    #[test]
    fn training_curves_write_a_png_of_their_size_atomically() {
        if ensure_font().is_err() {
            eprintln!("skipped: no system font for plot labels");
            return;
        }
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("curve.png");
        let rows = [
            row(1, 0.1, None),
            row(50, 0.01, Some(18.0)),
            row(100, 0.005, Some(21.0)),
        ];
        training_curves(&path, &rows).unwrap();
        let img = image::open(&path).unwrap();
        assert_eq!((img.width(), img.height()), (1200, 800));
        // The plot is not blank: the curves put colour on the white.
        let rgb = img.to_rgb8();
        assert!(
            rgb.pixels().any(|p| p.0[2] > 150 && p.0[0] < 100),
            "no blue curve"
        );
        let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
        assert_eq!(left.len(), 1, "no temporary is left beside it");
        // An empty log draws nothing.
        training_curves(&tmp.path().join("none.png"), &[]).unwrap();
        assert!(!tmp.path().join("none.png").exists());
    }

    #[test]
    fn an_unwritable_picture_is_named() {
        if ensure_font().is_err() {
            eprintln!("skipped: no system font for plot labels");
            return;
        }
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("missing/curve.png");
        let e = training_curves(&path, &[row(1, 0.1, Some(10.0))]).unwrap_err();
        assert!(e.to_string().contains("missing/curve.png"), "{e}");
    }
}
