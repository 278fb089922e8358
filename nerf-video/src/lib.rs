//! Frames of a rendered path into animations.
//!
//! A path's frames are PNG files `frame_0000.png`, `frame_0001.png`, ... in a folder
//! ([`Frames`]); once all of them exist they become a looping GIF ([`write_gif`], by the
//! `image` crate) or an H.264 MP4 ([`write_mp4`], by the `ffmpeg` program, which users have:
//! [`check_ffmpeg`] says early when it is missing). Both are written atomically: a killed
//! process leaves the old file or the new one.
#![deny(missing_docs)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// What went wrong writing an animation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VideoError {
    /// The ffmpeg program is not on `PATH`.
    #[error(
        "{0}: writing MP4 needs the ffmpeg program, which is not on PATH (Debian/Ubuntu: sudo apt-get install ffmpeg, the `ffmpeg` package); or write a .gif instead"
    )]
    NoFfmpeg(PathBuf),
    /// ffmpeg ran and failed.
    #[error("{path}: ffmpeg failed: {message}")]
    Ffmpeg {
        /// The video.
        path: PathBuf,
        /// ffmpeg's own message.
        message: String,
    },
    /// A frame does not read, or a file cannot be written.
    #[error("{path}: {cause}")]
    File {
        /// The file.
        path: PathBuf,
        /// What happened.
        cause: String,
    },
    /// Frames per second that are not a positive number.
    #[error("{0} frames per second: use a positive number")]
    Fps(f64),
}

fn file_error(path: &Path, cause: impl std::fmt::Display) -> VideoError {
    VideoError::File {
        path: path.to_path_buf(),
        cause: cause.to_string(),
    }
}

/// What a path is written as besides its frames, from the output's extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Animation {
    /// Frames only (the output is their folder).
    None,
    /// An animated GIF.
    Gif,
    /// An H.264 MP4.
    Mp4,
}

impl Animation {
    /// `.gif` or `.mp4` (any case), else frames only.
    pub fn of(path: &Path) -> Self {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("gif") => Self::Gif,
            Some("mp4") => Self::Mp4,
            _ => Self::None,
        }
    }
}

/// The frames of a path of `total` poses in one folder: `frame_0000.png` and so on (other
/// files of a frame, such as its depth or pose, share its stem).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frames {
    /// The folder.
    pub dir: PathBuf,
    /// Frames in the whole path.
    pub total: usize,
}

impl Frames {
    /// The frames written for the output `out`: into `out` itself when it is a folder,
    /// else into `STEM_frames` beside the animation.
    pub fn for_output(out: &Path, total: usize) -> Self {
        let dir = match Animation::of(out) {
            Animation::None => out.to_path_buf(),
            _ => {
                let stem = out
                    .file_stem()
                    .map_or("path".into(), |s| s.to_string_lossy().into_owned());
                out.with_file_name(format!("{stem}_frames"))
            }
        };
        Self { dir, total }
    }

    /// Frame `i`'s stem, `frame_0042`.
    pub fn stem(i: usize) -> String {
        format!("frame_{i:04}")
    }

    /// Frame `i`'s PNG.
    pub fn png(&self, i: usize) -> PathBuf {
        self.dir.join(format!("{}.png", Self::stem(i)))
    }

    /// Every frame's PNG, in order.
    pub fn pngs(&self) -> Vec<PathBuf> {
        (0..self.total).map(|i| self.png(i)).collect()
    }

    /// How many of the frames exist (a path split across machines is complete when all do).
    pub fn present(&self) -> usize {
        self.pngs().iter().filter(|p| p.is_file()).count()
    }
}

/// What [`Frames::finish`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Finished {
    /// Nothing: the output is the frames' folder.
    Frames,
    /// Nothing yet: only this many of the frames exist (another call completes them).
    Incomplete(usize),
    /// The GIF.
    Gif,
    /// The MP4, and with depth frames (`frame_0000_depth.png`...) their MP4 beside it.
    Mp4(Option<PathBuf>),
}

impl Frames {
    /// Once every frame exists, the animation `out` asks for at `fps` (with `depth`, an MP4's
    /// depth video `STEM_depth.mp4` too).
    ///
    /// # Errors
    /// As [`write_gif`] and [`write_mp4`].
    pub fn finish(&self, out: &Path, fps: f64, depth: bool) -> Result<Finished, VideoError> {
        let animation = Animation::of(out);
        if animation == Animation::None {
            return Ok(Finished::Frames);
        }
        let present = self.present();
        if present < self.total {
            return Ok(Finished::Incomplete(present));
        }
        if animation == Animation::Gif {
            write_gif(out, &self.pngs(), fps)?;
            return Ok(Finished::Gif);
        }
        write_mp4(out, self, "", fps)?;
        if !depth {
            return Ok(Finished::Mp4(None));
        }
        let stem = out
            .file_stem()
            .map_or("video".into(), |s| s.to_string_lossy().into_owned());
        let depth_video = out.with_file_name(format!("{stem}_depth.mp4"));
        write_mp4(&depth_video, self, "_depth", fps)?;
        Ok(Finished::Mp4(Some(depth_video)))
    }
}

/// Fails when writing `out` needs ffmpeg (an MP4) and there is none: called before any
/// frame is rendered.
///
/// # Errors
/// [`VideoError::NoFfmpeg`].
pub fn check_ffmpeg(out: &Path) -> Result<(), VideoError> {
    if Animation::of(out) != Animation::Mp4 {
        return Ok(());
    }
    let found = Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    match found {
        true => Ok(()),
        false => Err(VideoError::NoFfmpeg(out.to_path_buf())),
    }
}

/// Fails for frames per second that are not a positive number.
///
/// # Errors
/// [`VideoError::Fps`].
pub fn check_fps(fps: f64) -> Result<(), VideoError> {
    match fps.is_finite() && fps > 0.0 {
        true => Ok(()),
        false => Err(VideoError::Fps(fps)),
    }
}

/// Encodes `frames.dir/frame_%04d{suffix}.png` as H.264 MP4 at `fps` into `out`, through
/// ffmpeg writing a temporary sibling that is renamed when it succeeds.
///
/// # Errors
/// [`VideoError::Ffmpeg`] with ffmpeg's message, [`VideoError::NoFfmpeg`],
/// [`VideoError::Fps`].
pub fn write_mp4(out: &Path, frames: &Frames, suffix: &str, fps: f64) -> Result<(), VideoError> {
    check_fps(fps)?;
    let name = out
        .file_name()
        .map_or("video.mp4".into(), |n| n.to_string_lossy().into_owned());
    let tmp = out.with_file_name(nerf_fs::temporary_prefix(&name) + ".mp4");
    let output = Command::new("ffmpeg")
        .args(["-y", "-loglevel", "error", "-framerate", &fps.to_string()])
        .args(["-start_number", "0", "-i"])
        .arg(frames.dir.join(format!("frame_%04d{suffix}.png")))
        // H.264 needs even sizes; yuv420p plays everywhere.
        .args(["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264"])
        .args(["-pix_fmt", "yuv420p", "-movflags", "+faststart"])
        .arg(&tmp)
        .output()
        .map_err(|_| VideoError::NoFfmpeg(out.to_path_buf()))?;
    if !output.status.success() {
        let _ = std::fs::remove_file(&tmp);
        return Err(VideoError::Ffmpeg {
            path: out.to_path_buf(),
            message: String::from_utf8_lossy(&output.stderr).trim().to_string(),
        });
    }
    std::fs::rename(&tmp, out).map_err(|e| file_error(out, format!("cannot write: {e}")))
}

/// An animated GIF of the PNG `frames` at `fps` frames per second, looping, written to
/// `path` atomically.
///
/// # Errors
/// [`VideoError::File`] for a frame that does not read or a GIF that cannot be written,
/// [`VideoError::Fps`].
pub fn write_gif(path: &Path, frames: &[PathBuf], fps: f64) -> Result<(), VideoError> {
    use image::codecs::gif::{GifEncoder, Repeat};
    check_fps(fps)?;
    let mut bytes = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut bytes, 10);
        enc.set_repeat(Repeat::Infinite)
            .map_err(|e| file_error(path, format!("cannot encode: {e}")))?;
        let delay = image::Delay::from_numer_denom_ms((1000.0 / fps).round() as u32, 1);
        for f in frames {
            let img = image::open(f)
                .map_err(|e| file_error(f, format!("cannot read frame: {e}")))?
                .to_rgba8();
            enc.encode_frame(image::Frame::from_parts(img, 0, 0, delay))
                .map_err(|e| file_error(path, format!("cannot encode: {e}")))?;
        }
    }
    nerf_fs::write_bytes(path, &bytes).map_err(|e| file_error(path, format!("cannot write: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(path: &Path, shade: u8) {
        image::RgbImage::from_pixel(6, 4, image::Rgb([shade, 0, 255 - shade]))
            .save(path)
            .unwrap();
    }

    #[test]
    fn the_output_names_the_animation_and_the_frames_folder() {
        assert_eq!(Animation::of(Path::new("a/orbit.GIF")), Animation::Gif);
        assert_eq!(Animation::of(Path::new("orbit.mp4")), Animation::Mp4);
        assert_eq!(Animation::of(Path::new("frames")), Animation::None);
        let f = Frames::for_output(Path::new("out/orbit.gif"), 3);
        assert_eq!(f.dir, Path::new("out/orbit_frames"));
        assert_eq!(f.png(2), Path::new("out/orbit_frames/frame_0002.png"));
        assert_eq!(
            Frames::for_output(Path::new("out/f"), 1).dir,
            Path::new("out/f")
        );
    }

    #[test]
    fn a_gif_holds_every_frame_and_loops() {
        let tmp = tempfile::tempdir().unwrap();
        let frames = Frames {
            dir: tmp.path().to_path_buf(),
            total: 3,
        };
        for i in 0..2 {
            frame(&frames.png(i), 40 * i as u8);
        }
        assert_eq!(frames.present(), 2);
        let gif = tmp.path().join("a.gif");
        let e = write_gif(&gif, &frames.pngs(), 10.0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("frame_0002.png") && e.contains("cannot read frame"),
            "{e}"
        );
        assert!(!gif.exists(), "nothing is written when a frame is missing");
        frame(&frames.png(2), 200);
        write_gif(&gif, &frames.pngs(), 10.0).unwrap();
        use image::AnimationDecoder;
        let file = std::io::BufReader::new(std::fs::File::open(&gif).unwrap());
        let decoded = image::codecs::gif::GifDecoder::new(file).unwrap();
        let read = decoded.into_frames().collect_frames().unwrap();
        assert_eq!(read.len(), 3);
        assert_eq!(read[0].delay().numer_denom_ms(), (100, 1));
        assert_eq!(read[2].buffer().dimensions(), (6, 4));
    }

    #[test]
    fn bad_fps_is_refused_before_any_work() {
        let tmp = tempfile::tempdir().unwrap();
        for fps in [0.0, -1.0, f64::NAN] {
            let e = write_gif(&tmp.path().join("a.gif"), &[], fps).unwrap_err();
            assert!(matches!(e, VideoError::Fps(_)), "{e}");
        }
    }

    #[test]
    fn finishing_writes_the_animation_once_every_frame_exists() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("orbit.gif");
        let frames = Frames::for_output(&out, 2);
        std::fs::create_dir_all(&frames.dir).unwrap();
        frame(&frames.png(0), 10);
        assert_eq!(
            frames.finish(&out, 10.0, false).unwrap(),
            Finished::Incomplete(1)
        );
        assert!(!out.exists());
        frame(&frames.png(1), 90);
        assert_eq!(frames.finish(&out, 10.0, false).unwrap(), Finished::Gif);
        assert!(out.is_file());
        let folder = Frames::for_output(&frames.dir, 2);
        assert_eq!(
            folder.finish(&frames.dir, 10.0, false).unwrap(),
            Finished::Frames
        );
    }
}
