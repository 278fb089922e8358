//! COLMAP's text model format: `cameras.txt`, `images.txt` (two lines per image, the second
//! possibly empty), `points3D.txt`; `#` comments and blank lines between records.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::str::FromStr;

use super::{
    Camera, CameraModel, Image, Point2D, Point3D, TrackElement, check_camera, check_image_pose,
    check_point3d,
};
use crate::ColmapError;
use crate::io::write_atomically;

/// A text file being parsed: its path for messages, and its lines numbered from 1.
struct Lines<'a> {
    path: &'a Path,
    lines: std::iter::Enumerate<std::str::Lines<'a>>,
}

impl<'a> Lines<'a> {
    fn new(path: &'a Path, text: &'a str) -> Self {
        Self {
            path,
            lines: text.lines().enumerate(),
        }
    }

    /// The next line that is neither blank nor a comment, with its number.
    fn next_record(&mut self) -> Option<(usize, &'a str)> {
        self.lines
            .by_ref()
            .map(|(i, l)| (i + 1, l.trim()))
            .find(|(_, l)| !l.is_empty() && !l.starts_with('#'))
    }

    /// The very next line, whatever it holds (an image's points line may be empty).
    fn next_raw(&mut self) -> Option<(usize, &'a str)> {
        self.lines.next().map(|(i, l)| (i + 1, l.trim()))
    }

    fn error(&self, line: usize, message: impl Into<String>) -> ColmapError {
        ColmapError::Text {
            path: self.path.to_path_buf(),
            line,
            message: message.into(),
        }
    }
}

fn read(path: &Path) -> Result<String, ColmapError> {
    std::fs::read_to_string(path).map_err(|e| ColmapError::io(path, e))
}

/// The first `n` whitespace-separated fields of `line`, then the rest of it (trimmed, if
/// not empty) as one last field: image names may contain spaces.
fn leading_fields(line: &str, n: usize) -> Vec<&str> {
    let mut fields = Vec::with_capacity(n + 1);
    let mut rest = line.trim();
    while fields.len() < n && !rest.is_empty() {
        let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
        fields.push(&rest[..end]);
        rest = rest[end..].trim_start();
    }
    if !rest.is_empty() {
        fields.push(rest);
    }
    fields
}

/// Parses field `name` of a record.
fn field<T: FromStr>(
    lines: &Lines<'_>,
    line: usize,
    name: &str,
    token: &str,
) -> Result<T, ColmapError> {
    token
        .parse()
        .map_err(|_| lines.error(line, format!("{name}: cannot parse {token:?}")))
}

fn insert_unique<K: Ord + Copy + std::fmt::Display, V>(
    map: &mut BTreeMap<K, V>,
    key: K,
    value: V,
    lines: &Lines<'_>,
    line: usize,
    what: &str,
) -> Result<(), ColmapError> {
    if map.insert(key, value).is_some() {
        return Err(lines.error(line, format!("duplicate {what} id {key}")));
    }
    Ok(())
}

/// Reads `cameras.txt`: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]` per line.
///
/// # Errors
/// [`ColmapError::Text`] naming the line: too few fields, an unknown model, a parameter count
/// that does not match the model, a non-finite parameter, a duplicate id.
pub fn read_cameras_text(path: &Path) -> Result<BTreeMap<u32, Camera>, ColmapError> {
    parse_cameras_text(&read(path)?, path)
}

/// Parses the text of a `cameras.txt` file with the checks of [`read_cameras_text`]; `path` only
/// names the source in errors.
///
/// # Errors
/// As [`read_cameras_text`].
pub fn parse_cameras_text(text: &str, path: &Path) -> Result<BTreeMap<u32, Camera>, ColmapError> {
    let mut lines = Lines::new(path, text);
    let mut cameras = BTreeMap::new();
    while let Some((n, line)) = lines.next_record() {
        let t: Vec<&str> = line.split_whitespace().collect();
        if t.len() < 4 {
            return Err(lines.error(
                n,
                format!(
                    "expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], found {} fields",
                    t.len()
                ),
            ));
        }
        let model = CameraModel::from_name(t[1])
            .ok_or_else(|| lines.error(n, format!("unknown camera model {:?}", t[1])))?;
        let camera = Camera {
            id: field(&lines, n, "CAMERA_ID", t[0])?,
            model,
            width: field(&lines, n, "WIDTH", t[2])?,
            height: field(&lines, n, "HEIGHT", t[3])?,
            params: t[4..]
                .iter()
                .map(|p| field(&lines, n, "PARAMS", p))
                .collect::<Result<_, _>>()?,
        };
        check_camera(&camera).map_err(|m| lines.error(n, m))?;
        insert_unique(&mut cameras, camera.id, camera, &lines, n, "camera")?;
    }
    Ok(cameras)
}

/// Reads `images.txt`: `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`, then a line of
/// `X Y POINT3D_ID` triples (`-1` for none), which may be empty.
///
/// # Errors
/// [`ColmapError::Text`] naming the line: missing fields, a zero or non-finite quaternion, a
/// non-finite translation, a points line not made of triples, a missing points line, a
/// duplicate id.
pub fn read_images_text(path: &Path) -> Result<BTreeMap<u32, Image>, ColmapError> {
    parse_images_text(&read(path)?, path)
}

/// Parses the text of a `images.txt` file with the checks of [`read_images_text`]; `path` only
/// names the source in errors.
///
/// # Errors
/// As [`read_images_text`].
pub fn parse_images_text(text: &str, path: &Path) -> Result<BTreeMap<u32, Image>, ColmapError> {
    let mut lines = Lines::new(path, text);
    let mut images = BTreeMap::new();
    while let Some((n, line)) = lines.next_record() {
        let t = leading_fields(line, 9);
        if t.len() < 10 {
            return Err(lines.error(
                n,
                format!(
                    "expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, found {} fields",
                    t.len()
                ),
            ));
        }
        let num = |i: usize, name: &str| field::<f64>(&lines, n, name, t[i]);
        let id: u32 = field(&lines, n, "IMAGE_ID", t[0])?;
        let qvec = [num(1, "QW")?, num(2, "QX")?, num(3, "QY")?, num(4, "QZ")?];
        let tvec = [num(5, "TX")?, num(6, "TY")?, num(7, "TZ")?];
        check_image_pose(id, &qvec, &tvec).map_err(|m| lines.error(n, m))?;
        let camera_id = field(&lines, n, "CAMERA_ID", t[8])?;
        let name = t[9].trim().to_owned();
        let Some((pn, points_line)) = lines.next_raw() else {
            return Err(lines.error(
                n + 1,
                format!("image {id}: the POINTS2D line is missing (end of file)"),
            ));
        };
        let p: Vec<&str> = points_line.split_whitespace().collect();
        if !p.len().is_multiple_of(3) {
            return Err(lines.error(
                pn,
                format!(
                    "image {id}: POINTS2D has {} values, not a multiple of 3 (X Y POINT3D_ID)",
                    p.len()
                ),
            ));
        }
        let points2d = p
            .chunks_exact(3)
            .map(|c| {
                let id3: i64 = field(&lines, pn, "POINT3D_ID", c[2])?;
                Ok(Point2D {
                    x: field(&lines, pn, "X", c[0])?,
                    y: field(&lines, pn, "Y", c[1])?,
                    point3d_id: u64::try_from(id3).ok(),
                })
            })
            .collect::<Result<Vec<_>, ColmapError>>()?;
        let image = Image {
            id,
            qvec,
            tvec,
            camera_id,
            name,
            points2d,
        };
        insert_unique(&mut images, id, image, &lines, n, "image")?;
    }
    Ok(images)
}

/// Reads `points3D.txt`: `POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)*`.
///
/// # Errors
/// [`ColmapError::Text`] naming the line: missing fields, a colour outside 0..255, a track
/// not made of pairs, a non-finite number, a duplicate id.
pub fn read_points3d_text(path: &Path) -> Result<BTreeMap<u64, Point3D>, ColmapError> {
    parse_points3d_text(&read(path)?, path)
}

/// Parses the text of a `points3D.txt` file with the checks of [`read_points3d_text`]; `path` only
/// names the source in errors.
///
/// # Errors
/// As [`read_points3d_text`].
pub fn parse_points3d_text(text: &str, path: &Path) -> Result<BTreeMap<u64, Point3D>, ColmapError> {
    let mut lines = Lines::new(path, text);
    let mut points = BTreeMap::new();
    while let Some((n, line)) = lines.next_record() {
        let t: Vec<&str> = line.split_whitespace().collect();
        if t.len() < 8 || !(t.len() - 8).is_multiple_of(2) {
            return Err(lines.error(
                n,
                format!("expected POINT3D_ID X Y Z R G B ERROR and (IMAGE_ID POINT2D_IDX) pairs, found {} fields", t.len()),
            ));
        }
        let point = Point3D {
            id: field(&lines, n, "POINT3D_ID", t[0])?,
            xyz: [
                field(&lines, n, "X", t[1])?,
                field(&lines, n, "Y", t[2])?,
                field(&lines, n, "Z", t[3])?,
            ],
            rgb: [
                field(&lines, n, "R", t[4])?,
                field(&lines, n, "G", t[5])?,
                field(&lines, n, "B", t[6])?,
            ],
            error: field(&lines, n, "ERROR", t[7])?,
            track: t[8..]
                .chunks_exact(2)
                .map(|c| {
                    Ok(TrackElement {
                        image_id: field(&lines, n, "IMAGE_ID", c[0])?,
                        point2d_idx: field(&lines, n, "POINT2D_IDX", c[1])?,
                    })
                })
                .collect::<Result<_, ColmapError>>()?,
        };
        check_point3d(&point).map_err(|m| lines.error(n, m))?;
        insert_unique(&mut points, point.id, point, &lines, n, "point")?;
    }
    Ok(points)
}

/// Writes `cameras.txt` (numbers in Rust's shortest round-trip form).
///
/// # Errors
/// [`ColmapError::Io`] naming the file.
pub fn write_cameras_text(path: &Path, cameras: &BTreeMap<u32, Camera>) -> Result<(), ColmapError> {
    let mut s = String::new();
    s.push_str("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    let _ = writeln!(s, "# Number of cameras: {}", cameras.len());
    for c in cameras.values() {
        let _ = write!(s, "{} {} {} {}", c.id, c.model, c.width, c.height);
        for p in &c.params {
            let _ = write!(s, " {p}");
        }
        s.push('\n');
    }
    write_atomically(path, s.as_bytes())
}

/// Writes `images.txt`.
///
/// # Errors
/// [`ColmapError::Io`] naming the file.
pub fn write_images_text(path: &Path, images: &BTreeMap<u32, Image>) -> Result<(), ColmapError> {
    let mut s = String::new();
    let observations: usize = images
        .values()
        .map(|i| i.points2d.iter().filter(|p| p.point3d_id.is_some()).count())
        .sum();
    s.push_str("# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    let mean = if images.is_empty() {
        0.0
    } else {
        observations as f64 / images.len() as f64
    };
    let _ = writeln!(
        s,
        "# Number of images: {}, mean observations per image: {mean}",
        images.len()
    );
    for i in images.values() {
        let [qw, qx, qy, qz] = i.qvec;
        let [tx, ty, tz] = i.tvec;
        let _ = writeln!(
            s,
            "{} {qw} {qx} {qy} {qz} {tx} {ty} {tz} {} {}",
            i.id, i.camera_id, i.name
        );
        for (k, p) in i.points2d.iter().enumerate() {
            if k > 0 {
                s.push(' ');
            }
            match p.point3d_id {
                Some(id) => {
                    let _ = write!(s, "{} {} {id}", p.x, p.y);
                }
                None => {
                    let _ = write!(s, "{} {} -1", p.x, p.y);
                }
            }
        }
        s.push('\n');
    }
    write_atomically(path, s.as_bytes())
}

/// Writes `points3D.txt`.
///
/// # Errors
/// [`ColmapError::Io`] naming the file.
pub fn write_points3d_text(
    path: &Path,
    points: &BTreeMap<u64, Point3D>,
) -> Result<(), ColmapError> {
    let mut s = String::new();
    let track: usize = points.values().map(|p| p.track.len()).sum();
    let mean = if points.is_empty() {
        0.0
    } else {
        track as f64 / points.len() as f64
    };
    s.push_str("# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    let _ = writeln!(
        s,
        "# Number of points: {}, mean track length: {mean}",
        points.len()
    );
    for p in points.values() {
        let [x, y, z] = p.xyz;
        let [r, g, b] = p.rgb;
        let _ = write!(s, "{} {x} {y} {z} {r} {g} {b} {}", p.id, p.error);
        for t in &p.track {
            let _ = write!(s, " {} {}", t.image_id, t.point2d_idx);
        }
        s.push('\n');
    }
    write_atomically(path, s.as_bytes())
}
