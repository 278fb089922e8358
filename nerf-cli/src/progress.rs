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

/// A bar over the images a load reads (`cameras_only`: the cameras alone), and the
/// [`nerf_data::LoadOptions`] reporting to it.
fn loading<'a>(
    cameras_only: bool,
    downscale: u32,
    background: [f32; 3],
    report: &'a (dyn Fn(usize, usize) + Sync),
) -> nerf_data::LoadOptions<'a> {
    nerf_data::LoadOptions {
        downscale,
        background,
        progress: Some(report),
        cameras_only,
    }
}

fn load_bar(cameras_only: bool) -> ProgressBar {
    bar(
        0,
        if cameras_only {
            "loading cameras"
        } else {
            "loading images"
        },
    )
}

/// `nerf_data::load` with a bar over the images (`cameras_only`: the cameras alone).
pub fn load(
    path: &std::path::Path,
    downscale: u32,
    background: [f32; 3],
    cameras_only: bool,
) -> anyhow::Result<nerf_data::Dataset> {
    let bar = load_bar(cameras_only);
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let data = nerf_data::load(path, &loading(cameras_only, downscale, background, &report))?;
    bar.finish_and_clear();
    Ok(data)
}

/// [`load`] for a trained run: [`nerf_train::TrainedRun::dataset`], its dataset less the
/// images it left out.
pub fn load_run(
    run: &nerf_train::TrainedRun,
    path: &std::path::Path,
    downscale: u32,
    background: [f32; 3],
    cameras_only: bool,
) -> anyhow::Result<nerf_data::Dataset> {
    let bar = load_bar(cameras_only);
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let data = run.dataset(path, &loading(cameras_only, downscale, background, &report))?;
    bar.finish_and_clear();
    Ok(data)
}
