//! The messages of the page and the server. The page sends small JSON texts that move the
//! camera; anything malformed, oversized, unknown or out of range closes that connection.

use serde::Deserialize;

/// The largest message the page may send, bytes.
pub const MAX_MESSAGE: usize = 16 * 1024;
/// The largest frame the page may ask for, pixels.
pub const MAX_PIXELS: u64 = 3840 * 2160;

/// What the page asks.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    /// Orbit about the target by these angles, radians (a drag).
    Orbit {
        /// Azimuth change.
        dx: f64,
        /// Elevation change.
        dy: f64,
    },
    /// Move the target in the view plane, in units of the distance (a right-drag).
    Pan {
        /// To the right.
        dx: f64,
        /// Up.
        dy: f64,
    },
    /// Multiply the distance (a wheel step).
    Zoom {
        /// The factor.
        factor: f64,
    },
    /// Fly: one of `w a s d q e` (forward, left, back, right, down, up).
    Fly {
        /// The key.
        key: String,
    },
    /// The vertical field of view, degrees.
    Fov {
        /// Degrees.
        degrees: f64,
    },
    /// The frame size the page shows.
    Size {
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
    },
    /// What to show: `rgb`, `depth` or `opacity`.
    View {
        /// The mode.
        mode: String,
    },
    /// Draw the training cameras.
    Frustums {
        /// Shown or not.
        show: bool,
    },
    /// Back to the scene's own first view.
    Reset,
    /// To training camera `camera`: its render beside its photo, with the PSNR.
    Jump {
        /// Its index.
        camera: usize,
    },
    /// Add the current view to the camera path.
    Keyframe,
    /// Empty the camera path.
    ClearKeyframes,
    /// Save the camera path as nerfstudio's camera_path.json in the run folder.
    SavePath {
        /// Seconds between keyframes when played.
        #[serde(default)]
        seconds_per_keyframe: Option<f64>,
    },
    /// Replace the keyframes with the cameras of the run's camera_path.json.
    LoadPath,
    /// Play the keyframes as a path (any camera move stops it).
    Play {
        /// Seconds between keyframes.
        #[serde(default)]
        seconds_per_keyframe: Option<f64>,
    },
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct Refused(pub String);

fn finite(name: &str, v: f64, lo: f64, hi: f64) -> Result<(), Refused> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(Refused(format!(
            "{name} {v} is not a number in [{lo}, {hi}]"
        )))
    }
}

/// Parses and checks one message from the page.
///
/// # Errors
/// [`Refused`] naming what is wrong: not JSON, an unknown type or field, a number that is not
/// finite or out of range, an unknown key or mode.
pub fn parse(text: &str) -> Result<Request, Refused> {
    if text.len() > MAX_MESSAGE {
        return Err(Refused(format!(
            "a message of {} bytes (at most {MAX_MESSAGE})",
            text.len()
        )));
    }
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| Refused(format!("not a message: {e}")))?;
    let fields = value.as_object().map_or(0, serde_json::Map::len);
    let r: Request =
        serde_json::from_value(value).map_err(|e| Refused(format!("not a message: {e}")))?;
    // serde lets unknown fields through on variants without fields: refuse them here.
    if matches!(
        r,
        Request::Reset | Request::Keyframe | Request::ClearKeyframes | Request::LoadPath
    ) && fields != 1
    {
        return Err(Refused(
            "not a message: unknown fields beside \"type\"".into(),
        ));
    }
    match &r {
        Request::Orbit { dx, dy } | Request::Pan { dx, dy } => {
            finite("dx", *dx, -10.0, 10.0)?;
            finite("dy", *dy, -10.0, 10.0)?;
        }
        Request::Zoom { factor } => finite("factor", *factor, 0.01, 100.0)?,
        Request::Fov { degrees } => finite("degrees", *degrees, 5.0, 150.0)?,
        Request::Fly { key } if !matches!(key.as_str(), "w" | "a" | "s" | "d" | "q" | "e") => {
            return Err(Refused(format!("fly key {key:?} (one of w a s d q e)")));
        }
        Request::View { mode } if !matches!(mode.as_str(), "rgb" | "depth" | "opacity") => {
            return Err(Refused(format!("view {mode:?} (rgb, depth or opacity)")));
        }
        Request::Size { width, height } => {
            let pixels = u64::from(*width) * u64::from(*height);
            if *width < 16 || *height < 16 || pixels > MAX_PIXELS {
                return Err(Refused(format!(
                    "a frame of {width}x{height} (16 to {MAX_PIXELS} pixels)"
                )));
            }
        }
        Request::SavePath {
            seconds_per_keyframe: Some(s),
        }
        | Request::Play {
            seconds_per_keyframe: Some(s),
        } => finite("seconds_per_keyframe", *s, 0.05, 600.0)?,
        _ => {}
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn good_messages_parse() {
        assert_eq!(
            parse(r#"{"type":"orbit","dx":0.1,"dy":-0.2}"#).unwrap(),
            Request::Orbit { dx: 0.1, dy: -0.2 }
        );
        assert_eq!(parse(r#"{"type":"reset"}"#).unwrap(), Request::Reset);
        assert_eq!(parse(r#"{"type":"load_path"}"#).unwrap(), Request::LoadPath);
        assert_eq!(
            parse(r#"{"type":"play","seconds_per_keyframe":1.5}"#).unwrap(),
            Request::Play {
                seconds_per_keyframe: Some(1.5)
            }
        );
        assert_eq!(
            parse(r#"{"type":"save_path"}"#).unwrap(),
            Request::SavePath {
                seconds_per_keyframe: None
            }
        );
    }

    #[test]
    fn bad_messages_are_refused_with_a_reason() {
        for (text, why) in [
            ("{not json", "not a message"),
            (r#"{"type":"explode"}"#, "not a message"),
            (
                r#"{"type":"orbit","dx":0.1,"dy":0.1,"extra":1}"#,
                "not a message",
            ),
            (r#"{"type":"zoom","factor":0}"#, "factor"),
            (r#"{"type":"orbit","dx":1e308,"dy":0}"#, "dx"),
            (r#"{"type":"fov","degrees":-3}"#, "degrees"),
            (
                r#"{"type":"play","seconds_per_keyframe":1e9}"#,
                "seconds_per_keyframe",
            ),
            (
                r#"{"type":"load_path","path":"/etc/passwd"}"#,
                "not a message",
            ),
            (r#"{"type":"fly","key":"x"}"#, "fly key"),
            (r#"{"type":"view","mode":"../../etc/passwd"}"#, "view"),
            (
                r#"{"type":"size","width":100000,"height":100000}"#,
                "a frame of",
            ),
        ] {
            let e = parse(text).unwrap_err().0;
            assert!(e.contains(why), "{text}: {e}");
        }
        // NaN is not JSON at all.
        assert!(parse(r#"{"type":"zoom","factor":NaN}"#).is_err());
        let big = format!(r#"{{"type":"reset","x":"{}"}}"#, "a".repeat(MAX_MESSAGE));
        assert!(parse(&big).unwrap_err().0.contains("bytes"));
    }
}
