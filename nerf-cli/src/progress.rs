//! Progress bars for long work (hidden when stderr is not a terminal).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `total` items with a message, elapsed time and ETA.
pub fn bar(total: u64, message: &'static str) -> ProgressBar {
    let bar = ProgressBar::new(total);
    if let Ok(style) =
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed} (eta {eta})")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(message);
    bar
}

/// A bar over a time budget in seconds, with the message first.
pub fn seconds_bar(total_seconds: u64, message: &'static str) -> ProgressBar {
    let bar = ProgressBar::new(total_seconds);
    if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} s (eta {eta})") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(message);
    bar
}

/// `nerf_colmap::load` with a bar over the images (`cameras_only`: the cameras alone).
pub fn load(
    path: &std::path::Path,
    downscale: u32,
    background: [f32; 3],
    cameras_only: bool,
) -> anyhow::Result<nerf_colmap::Dataset> {
    let bar = bar(
        0,
        if cameras_only {
            "loading cameras"
        } else {
            "loading images"
        },
    );
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let options = nerf_colmap::LoadOptions {
        downscale,
        background,
        progress: Some(&report),
        cameras_only,
    };
    let data = nerf_colmap::load(path, &options)?;
    bar.finish_and_clear();
    Ok(data)
}

/// [`load`] for a trained run: its dataset less the images it left out (`--exclude`), so that
/// the splits are the ones it was trained and held out with.
pub fn load_run(
    run: &nerf_train::TrainedRun,
    path: &std::path::Path,
    downscale: u32,
    background: [f32; 3],
    cameras_only: bool,
) -> anyhow::Result<nerf_colmap::Dataset> {
    let data = load(path, downscale, background, cameras_only)?;
    if run.excluded().is_empty() {
        return Ok(data);
    }
    Ok(data.exclude(run.excluded(), path)?)
}
