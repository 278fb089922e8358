//! What the user gave: photo files, folders of photos, videos; sorted in the order a person
//! shot them (natural order, so `2.jpg` comes before `10.jpg`).

use std::path::{Path, PathBuf};

use crate::ProcessError;

/// File extensions read as photos (HEIC/HEIF through `heif-convert`).
pub const PHOTO_EXTENSIONS: &[&str] = &[
    "jpg", "jpeg", "png", "tif", "tiff", "webp", "bmp", "heic", "heif",
];
/// File extensions read as videos (anything else ffmpeg reads can be named explicitly).
pub const VIDEO_EXTENSIONS: &[&str] = &[
    "mp4", "mov", "m4v", "avi", "mkv", "webm", "mts", "m2ts", "3gp", "mpg", "mpeg", "wmv",
];

/// The inputs, sorted into photos and videos.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Inputs {
    /// Photo files, in natural order per folder, folders in the order given.
    pub photos: Vec<PathBuf>,
    /// Video files, in the order given.
    pub videos: Vec<PathBuf>,
    /// Files in a given folder that are neither, with why (reported, not fatal).
    pub skipped: Vec<(PathBuf, String)>,
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default()
}

/// Whether `path`'s extension is a photo's.
pub fn is_photo(path: &Path) -> bool {
    PHOTO_EXTENSIONS.contains(&extension(path).as_str())
}

/// Whether `path`'s extension is a video's.
pub fn is_video(path: &Path) -> bool {
    VIDEO_EXTENSIONS.contains(&extension(path).as_str())
}

/// Sorts the inputs: a folder contributes its photos and videos (not its subfolders); a file
/// named explicitly is a photo by its extension and a video otherwise (ffmpeg decides).
///
/// # Errors
/// [`ProcessError::Input`] for a path that does not exist, a folder with no photo or video,
/// or no inputs at all.
pub fn classify(paths: &[PathBuf]) -> Result<Inputs, ProcessError> {
    let mut inputs = Inputs::default();
    if paths.is_empty() {
        return Err(ProcessError::input(
            ".",
            "no inputs: name a folder of photos, photo files or videos",
        ));
    }
    for path in paths {
        if path.is_dir() {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(|e| ProcessError::io(path, e))?
                .filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| {
                    p.is_file()
                        && !p
                            .file_name()
                            .and_then(|n| n.to_str())
                            .is_some_and(|n| n.starts_with('.'))
                })
                .collect();
            entries.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
            let before = inputs.photos.len() + inputs.videos.len();
            for entry in entries {
                if is_photo(&entry) {
                    inputs.photos.push(entry);
                } else if is_video(&entry) {
                    inputs.videos.push(entry);
                } else {
                    inputs.skipped.push((
                        entry,
                        "neither a photo nor a video (by its extension)".into(),
                    ));
                }
            }
            if inputs.photos.len() + inputs.videos.len() == before {
                return Err(ProcessError::input(
                    path,
                    format!(
                        "no photos or videos in this folder (photos: {}; videos: {})",
                        PHOTO_EXTENSIONS.join(", "),
                        VIDEO_EXTENSIONS.join(", ")
                    ),
                ));
            }
        } else if path.is_file() {
            if is_photo(path) {
                inputs.photos.push(path.clone());
            } else {
                inputs.videos.push(path.clone());
            }
        } else {
            return Err(ProcessError::input(path, "no such file or folder"));
        }
    }
    Ok(inputs)
}

/// Compares strings with runs of digits as numbers: `frame2` < `frame10`.
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    let (mut a, mut b) = (a, b);
    loop {
        match (a.chars().next(), b.chars().next()) {
            (None, None) => return std::cmp::Ordering::Equal,
            (None, _) => return std::cmp::Ordering::Less,
            (_, None) => return std::cmp::Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let da = a.len() - a.trim_start_matches(|c: char| c.is_ascii_digit()).len();
                let db = b.len() - b.trim_start_matches(|c: char| c.is_ascii_digit()).len();
                let (na, nb) = (
                    a[..da].trim_start_matches('0'),
                    b[..db].trim_start_matches('0'),
                );
                let order = na.len().cmp(&nb.len()).then_with(|| na.cmp(nb));
                if order != std::cmp::Ordering::Equal {
                    return order;
                }
                a = &a[da..];
                b = &b[db..];
            }
            (Some(x), Some(y)) => {
                if x != y {
                    return x.cmp(&y);
                }
                a = &a[x.len_utf8()..];
                b = &b[y.len_utf8()..];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order_puts_numbers_in_order() {
        let mut v = vec!["10.jpg", "2.jpg", "1.jpg", "a10", "a9", "a09b"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, ["1.jpg", "2.jpg", "10.jpg", "a9", "a09b", "a10"]);
    }

    #[test]
    fn a_folder_is_sorted_into_photos_videos_and_others() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["b.JPG", "a.png", "clip.mov", "notes.txt", ".hidden.jpg"] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        let inputs = classify(&[dir.path().to_path_buf()]).unwrap();
        let names = |v: &[PathBuf]| {
            v.iter()
                .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
        };
        assert_eq!(names(&inputs.photos), ["a.png", "b.JPG"]);
        assert_eq!(names(&inputs.videos), ["clip.mov"]);
        assert_eq!(inputs.skipped.len(), 1);
        assert!(inputs.skipped[0].0.ends_with("notes.txt"));
    }

    #[test]
    fn empty_folders_and_missing_paths_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("readme.txt"), b"x").unwrap();
        let e = classify(&[dir.path().to_path_buf()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no photos or videos"), "{e}");
        let e = classify(&[dir.path().join("nope")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no such file"), "{e}");
        assert!(classify(&[]).is_err());
    }
}
