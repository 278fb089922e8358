//! Frames from a video: `ffprobe` for the frame count and rotation, ffmpeg for a few
//! candidates per wanted frame (upright: ffmpeg applies the rotation metadata), and of each
//! window of candidates the sharpest (`nerf check`'s Laplacian measure), skipping frames
//! that repeat the last one kept (a camera standing still).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use ndarray::Array3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::photos::{PreparedImage, fit};
use crate::{Ffmpeg, ProcessError};

/// Candidates decoded per wanted frame: the window the sharpest is chosen from.
pub const CANDIDATES_PER_FRAME: u64 = 4;
/// A video with fewer frames than this is refused: it cannot hold a capture.
pub const MIN_VIDEO_FRAMES: u64 = 8;
/// Width of the thumbnails compared to find repeated frames.
const THUMB_WIDTH: u32 = 64;
/// Mean absolute grey difference (0-1) below which a frame repeats the one before.
pub const DUPLICATE_DIFFERENCE: f64 = 0.006;
/// Sharpness is measured at most this wide (it is relative between frames of one video).
const SHARPNESS_WIDTH: u32 = 640;

/// What ffprobe says about a video's first video stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VideoInfo {
    /// Frames (packets counted).
    pub frames: u64,
    /// Width as displayed (after rotation).
    pub width: u32,
    /// Height as displayed.
    pub height: u32,
    /// The rotation metadata in degrees (phones record portrait video this way).
    pub rotation: i32,
    /// Frames per second.
    pub fps: f64,
}

/// Reads `video`'s frame count, size and rotation with ffprobe.
///
/// # Errors
/// [`ProcessError::Input`] when ffprobe cannot read it or it has no video stream.
pub fn probe(ffmpeg: &Ffmpeg, video: &Path) -> Result<VideoInfo, ProcessError> {
    let meta = std::fs::metadata(video).map_err(|e| ProcessError::io(video, e))?;
    if meta.len() == 0 {
        return Err(ProcessError::input(
            video,
            "an empty file (0 bytes), not a video",
        ));
    }
    let output = Command::new(&ffmpeg.ffprobe)
        .args(["-v", "error", "-select_streams", "v:0", "-count_packets"])
        .args([
            "-show_entries",
            "stream=nb_read_packets,r_frame_rate,width,height:stream_side_data=rotation:stream_tags=rotate",
            "-of",
            "json",
        ])
        .arg(video)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| ProcessError::io(&ffmpeg.ffprobe, e))?;
    let unreadable =
        |why: &str| ProcessError::input(video, format!("not a video ffmpeg can read: {why}"));
    if !output.status.success() {
        return Err(unreadable(String::from_utf8_lossy(&output.stderr).trim()));
    }
    let json: serde_json::Value = serde_json::from_slice(&output.stdout)
        .map_err(|e| unreadable(&format!("ffprobe's answer: {e}")))?;
    let Some(stream) = json["streams"].get(0) else {
        return Err(unreadable("it has no video stream"));
    };
    let number = |v: &serde_json::Value| {
        v.as_u64()
            .or_else(|| v.as_str().and_then(|s| s.parse().ok()))
    };
    let frames = number(&stream["nb_read_packets"]).unwrap_or(0);
    let (w, h) = (
        number(&stream["width"]).unwrap_or(0) as u32,
        number(&stream["height"]).unwrap_or(0) as u32,
    );
    let rotation = stream["side_data_list"]
        .as_array()
        .and_then(|l| l.iter().find_map(|s| s["rotation"].as_i64()))
        .or_else(|| {
            stream["tags"]["rotate"]
                .as_str()
                .and_then(|s| s.parse().ok())
        })
        .unwrap_or(0) as i32;
    let fps = stream["r_frame_rate"]
        .as_str()
        .and_then(|s| {
            let (n, d) = s.split_once('/')?;
            Some(n.parse::<f64>().ok()? / d.parse::<f64>().ok()?)
        })
        .filter(|f| f.is_finite() && *f > 0.0)
        .unwrap_or(30.0);
    if w == 0 || h == 0 {
        return Err(unreadable("its video stream has no size"));
    }
    if frames < MIN_VIDEO_FRAMES {
        return Err(ProcessError::input(
            video,
            format!(
                "only {frames} frames: a capture needs a video of a few seconds (at least {MIN_VIDEO_FRAMES} frames) moving around the scene"
            ),
        ));
    }
    let (width, height) = if rotation.rem_euclid(180) == 90 {
        (h, w)
    } else {
        (w, h)
    };
    Ok(VideoInfo {
        frames,
        width,
        height,
        rotation,
        fps,
    })
}

/// The frame-number step between candidates for `wanted` frames of a video of `frames`.
pub fn candidate_step(frames: u64, wanted: u64) -> u64 {
    (frames / (wanted.max(1) * CANDIDATES_PER_FRAME)).max(1)
}

/// Decodes every `step`-th frame of `video` into `dir` (`000000.jpg` is frame 0, the next is
/// frame `step`, ...), fitted to `max_size`; `progress` gets the count decoded so far.
///
/// # Errors
/// [`ProcessError::Input`] when ffmpeg fails on the video.
pub fn extract_candidates(
    ffmpeg: &Ffmpeg,
    video: &Path,
    info: &VideoInfo,
    step: u64,
    max_size: u32,
    dir: &Path,
    progress: &mut dyn FnMut(u64),
) -> Result<Vec<PathBuf>, ProcessError> {
    std::fs::create_dir_all(dir).map_err(|e| ProcessError::io(dir, e))?;
    let (w, h) = fit(info.width, info.height, max_size);
    // Even sizes: some decoders' chroma subsampling needs them.
    let (w, h) = (w.max(2) & !1, h.max(2) & !1);
    let filter = format!("select=not(mod(n\\,{step})),scale={w}:{h}:flags=lanczos");
    let mut child = Command::new(&ffmpeg.ffmpeg)
        .args(["-v", "error", "-nostdin", "-y", "-i"])
        .arg(video)
        .args(["-vf", &filter, "-fps_mode", "passthrough", "-q:v", "2"])
        .args(["-start_number", "0", "-progress", "pipe:1"])
        .arg(dir.join("%06d.jpg"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| ProcessError::io(&ffmpeg.ffmpeg, e))?;
    if let Some(out) = child.stdout.take() {
        use std::io::BufRead;
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if let Some(n) = line
                .strip_prefix("frame=")
                .and_then(|n| n.trim().parse().ok())
            {
                progress(n);
            }
        }
    }
    let output = child
        .wait_with_output()
        .map_err(|e| ProcessError::io(&ffmpeg.ffmpeg, e))?;
    if !output.status.success() {
        return Err(ProcessError::input(
            video,
            format!(
                "ffmpeg could not decode it: {}",
                String::from_utf8_lossy(&output.stderr).trim()
            ),
        ));
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| ProcessError::io(dir, e))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(ProcessError::input(video, "ffmpeg decoded no frames"));
    }
    Ok(files)
}

/// A candidate's sharpness and thumbnail.
#[derive(Debug, Clone)]
pub struct Candidate {
    /// The decoded file.
    pub path: PathBuf,
    /// Its frame number in the video.
    pub frame: u64,
    /// `nerf check`'s sharpness measure.
    pub sharpness: f64,
    /// A small grey thumbnail, for finding repeats.
    pub thumb: Vec<f32>,
}

fn to_array(img: &image::RgbImage) -> Array3<f32> {
    let (w, h) = img.dimensions();
    Array3::from_shape_fn((h as usize, w as usize, 3), |(y, x, c)| {
        f32::from(img.get_pixel(x as u32, y as u32)[c]) / 255.0
    })
}

/// Measures candidates (in parallel).
///
/// # Errors
/// [`ProcessError::Input`] for a candidate that cannot be read back.
pub fn measure(files: &[PathBuf], step: u64) -> Result<Vec<Candidate>, ProcessError> {
    files
        .par_iter()
        .enumerate()
        .map(|(i, path)| {
            let img = image::open(path)
                .map_err(|e| ProcessError::input(path, format!("a decoded frame: {e}")))?;
            let (w, h) = fit(img.width(), img.height(), SHARPNESS_WIDTH);
            let small = img
                .resize_exact(w, h, image::imageops::FilterType::Triangle)
                .to_rgb8();
            let sharpness = nerf_check::pixel_stats(&to_array(&small)).sharpness;
            let th = (THUMB_WIDTH * img.height() / img.width().max(1)).max(1);
            let thumb = img
                .resize_exact(THUMB_WIDTH, th, image::imageops::FilterType::Triangle)
                .to_luma8()
                .pixels()
                .map(|p| f32::from(p[0]) / 255.0)
                .collect();
            Ok(Candidate {
                path: path.clone(),
                frame: i as u64 * step,
                sharpness,
                thumb,
            })
        })
        .collect()
}

/// Mean absolute difference of two thumbnails (1 when their sizes differ).
pub fn difference(a: &[f32], b: &[f32]) -> f64 {
    if a.len() != b.len() || a.is_empty() {
        return 1.0;
    }
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from((x - y).abs()))
        .sum::<f64>()
        / a.len() as f64
}

/// Of `wanted` equal windows of the candidates, each one's sharpest, leaving out a pick that
/// repeats the last one kept. Returns the indices kept and how many repeats were left out.
pub fn select(candidates: &[Candidate], wanted: usize) -> (Vec<usize>, usize) {
    let n = candidates.len();
    let windows = wanted.clamp(1, n.max(1));
    let mut kept: Vec<usize> = Vec::new();
    let mut repeats = 0;
    for w in 0..windows {
        let (lo, hi) = (
            w * n / windows,
            ((w + 1) * n / windows).max(w * n / windows + 1),
        );
        let Some(best) = (lo..hi.min(n))
            .max_by(|&a, &b| candidates[a].sharpness.total_cmp(&candidates[b].sharpness))
        else {
            continue;
        };
        if let Some(&last) = kept.last()
            && difference(&candidates[last].thumb, &candidates[best].thumb) < DUPLICATE_DIFFERENCE
        {
            repeats += 1;
            continue;
        }
        kept.push(best);
    }
    (kept, repeats)
}

/// The name of a video's frame in `images/`: the video's name (spaces as `_`) and the frame
/// number, zero-padded to the video's length (at least 3 digits) so frames sort in time.
pub fn frame_name(video: &Path, frame: u64, frames: u64) -> String {
    let stem = video
        .file_stem()
        .map(|s| s.to_string_lossy().replace(char::is_whitespace, "_"))
        .unwrap_or_else(|| "video".into());
    let width = frames.saturating_sub(1).max(1).ilog10() as usize + 1;
    format!("{stem}_{frame:0width$}.jpg", width = width.max(3))
}

/// Moves the chosen candidates into `images` as [`frame_name`]s.
///
/// # Errors
/// [`ProcessError::Io`].
pub fn keep_frames(
    video: &Path,
    candidates: &[Candidate],
    kept: &[usize],
    images: &Path,
    info: &VideoInfo,
) -> Result<Vec<PreparedImage>, ProcessError> {
    let mut out = Vec::new();
    for &i in kept {
        let c = &candidates[i];
        let name = frame_name(video, c.frame, info.frames);
        let dest = images.join(&name);
        std::fs::rename(&c.path, &dest)
            .or_else(|_| std::fs::copy(&c.path, &dest).map(|_| ()))
            .map_err(|e| ProcessError::io(&dest, e))?;
        let (width, height) = image::image_dimensions(&dest)
            .map_err(|e| ProcessError::input(&dest, e.to_string()))?;
        let mut done = vec!["frame".to_string()];
        if info.rotation != 0 {
            done.push(format!("rotated {}", info.rotation));
        }
        out.push(PreparedImage {
            name,
            source: video.to_path_buf(),
            frame: Some(c.frame),
            width,
            height,
            camera: format!("video {}", video.display()),
            focal_px: None,
            sharpness: Some(c.sharpness),
            done,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(frame: u64, sharpness: f64, level: f32) -> Candidate {
        Candidate {
            path: PathBuf::from(format!("{frame}.jpg")),
            frame,
            sharpness,
            thumb: vec![level; 16],
        }
    }

    #[test]
    fn each_window_gives_its_sharpest() {
        let c: Vec<_> = (0..12)
            .map(|i| candidate(i, [1.0, 5.0, 2.0, 0.5][i as usize % 4], i as f32 / 12.0))
            .collect();
        let (kept, repeats) = select(&c, 3);
        assert_eq!(kept, [1, 5, 9]);
        assert_eq!(repeats, 0);
    }

    #[test]
    fn a_camera_standing_still_gives_one_frame() {
        // The first half does not move (same thumbnail), the second does.
        let c: Vec<_> = (0..20)
            .map(|i| candidate(i, 1.0, if i < 10 { 0.5 } else { i as f32 / 20.0 }))
            .collect();
        let (kept, repeats) = select(&c, 10);
        assert_eq!(repeats, 4, "{kept:?}");
        assert_eq!(kept.len(), 6);
    }

    #[test]
    fn fewer_candidates_than_wanted_keeps_them_all() {
        let c: Vec<_> = (0..3).map(|i| candidate(i, 1.0, i as f32)).collect();
        assert_eq!(select(&c, 10).0, [0, 1, 2]);
    }

    #[test]
    fn frame_names_sort_in_time() {
        let v = Path::new("my clip.MOV");
        assert_eq!(frame_name(v, 7, 60), "my_clip_007.jpg");
        assert_eq!(frame_name(v, 7, 12_000), "my_clip_00007.jpg");
    }

    #[test]
    fn steps_spread_candidates_over_the_video() {
        assert_eq!(candidate_step(1800, 150), 3);
        assert_eq!(candidate_step(100, 150), 1);
        assert_eq!(candidate_step(6000, 150), 10);
    }
}
