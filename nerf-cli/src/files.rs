//! Writing outputs: every file goes through `nerf_fs` (a temporary sibling, synced, renamed),
//! so a killed process leaves the old file or the new one.

use std::path::Path;

use anyhow::{Context, Result};
use ndarray::Array3;

/// Writes `bytes` to `path` atomically.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    nerf_fs::write_bytes(path, bytes).with_context(|| format!("{}: cannot write", path.display()))
}

/// Writes an RGB image in `[0, 1]` as an 8-bit PNG, atomically.
pub fn write_png(path: &Path, rgb: &Array3<f32>) -> Result<()> {
    let (h, w, _) = rgb.dim();
    let img = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        image::Rgb(std::array::from_fn(|c| {
            (rgb[[y as usize, x as usize, c]].clamp(0.0, 1.0) * 255.0).round() as u8
        }))
    });
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .with_context(|| format!("{}: cannot encode", path.display()))?;
    write_atomically(path, bytes.get_ref())
}

/// Creates the folder `path` (and its parents) unless it exists.
pub fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).with_context(|| format!("{}: cannot create", path.display()))
}
