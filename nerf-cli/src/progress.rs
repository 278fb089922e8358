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

/// Runs `f` with a bar over the images it reports loading (`message` beside it).
pub fn loading<T, E: Into<anyhow::Error>>(
    message: &'static str,
    f: impl FnOnce(nerf_train::LoadProgress<'_>) -> Result<T, E>,
) -> anyhow::Result<T> {
    let bar = bar(0, message);
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let result = f(Some(&report));
    bar.finish_and_clear();
    result.map_err(Into::into)
}

/// `nerf_data::load` with a bar over the images (`cameras_only`: the cameras alone); with
/// `run`, its dataset less the images it left out ([`nerf_train::TrainedRun::dataset`]).
pub fn load(
    path: &std::path::Path,
    downscale: u32,
    background: [f32; 3],
    cameras_only: bool,
    run: Option<&nerf_train::TrainedRun>,
) -> anyhow::Result<nerf_data::Dataset> {
    let message = match cameras_only {
        true => "loading cameras",
        false => "loading images",
    };
    loading(message, |progress| {
        let options = nerf_data::LoadOptions {
            downscale,
            background,
            progress,
            cameras_only,
        };
        match run {
            Some(run) => run.dataset(path, &options),
            None => Ok(nerf_data::load(path, &options)?),
        }
    })
}
