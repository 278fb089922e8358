//! Every setting's name, flat key, documentation and whether a resumed run may change it,
//! from one source: the [`settings!`] declaration of each section, which writes the struct
//! (with its documentation) and the section's [`Field`]s (with the same text). The parser of
//! `key=value` and of TOML files finds settings here.

use std::sync::LazyLock;

use crate::config::ConfigError;
use crate::{
    ComputeSettings, EncodingSettings, NetworkSettings, OccupancySettings, OptimizerSettings,
    SamplingSettings, ScheduleSettings,
};

/// One documented setting: its `section.key`, the flat key of files before sections, its
/// documentation, and whether a resumed run may change it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// `section.key` (or `preset`).
    pub path: &'static str,
    /// The key in flat files (nerf-rs before sections).
    pub flat: &'static str,
    /// The setting's documentation (its doc comment), for `config.toml`.
    pub doc: &'static str,
    /// A resumed run may change it ([`crate::TrainConfig::set_on_resume`]).
    pub resumable: bool,
}

impl Field {
    /// The documentation as one paragraph of plain text (rustdoc's links unwrapped).
    pub fn text(&self) -> String {
        let words: Vec<&str> = self.doc.split_whitespace().collect();
        words
            .join(" ")
            .replace("[`crate::", "`")
            .replace("[`", "`")
            .replace("`]", "`")
    }
}

/// Declares a section of the configuration: the struct, each field's documentation, serde
/// attributes in brackets, and its flat key (`= "key"`), `resumable` when a resumed run may
/// change it. The section's fields are `Section::FIELDS`, in declaration order.
macro_rules! settings {
    (
        $(#[doc = $sdoc:literal])*
        $section:literal => pub struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                $([$($attr:tt)*])?
                $field:ident : $ty:ty = $flat:literal $($resumable:ident)?,
            )*
        }
    ) => {
        $(#[doc = $sdoc])*
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct $name {
            $(
                $(#[doc = $doc])*
                $(#[$($attr)*])?
                pub $field: $ty,
            )*
        }

        impl $name {
            /// This section's settings, in file order.
            pub const FIELDS: &'static [$crate::Field] = &[
                $($crate::Field {
                    path: concat!($section, ".", stringify!($field)),
                    flat: $flat,
                    doc: concat!($($doc, "\n"),*),
                    resumable: settings!(@resumable $($resumable)?),
                },)*
            ];
        }
    };
    (@resumable) => { false };
    (@resumable resumable) => { true };
}
pub(crate) use settings;

/// Every setting, in file order, with its documentation.
pub static FIELDS: LazyLock<Vec<Field>> = LazyLock::new(|| {
    let preset = Field {
        path: "preset",
        flat: "preset",
        doc: "The preset this configuration started from.",
        resumable: false,
    };
    std::iter::once(preset)
        .chain(NetworkSettings::FIELDS.iter().copied())
        .chain(EncodingSettings::FIELDS.iter().copied())
        .chain(SamplingSettings::FIELDS.iter().copied())
        .chain(OccupancySettings::FIELDS.iter().copied())
        .chain(OptimizerSettings::FIELDS.iter().copied())
        .chain(ScheduleSettings::FIELDS.iter().copied())
        .chain(ComputeSettings::FIELDS.iter().copied())
        .collect()
});

/// The settings a resumed run may change ([`crate::TrainConfig::set_on_resume`]): the
/// learning rate and its decay, the batch size, and how often it logs, evaluates and saves.
pub static RESUMABLE: LazyLock<Vec<&'static str>> = LazyLock::new(|| {
    FIELDS
        .iter()
        .filter(|f| f.resumable)
        .map(|f| f.path)
        .collect()
});

/// The field a key names: `section.key`, or a flat key (`width`, `occupancy_grid`).
pub(super) fn field_of(key: &str) -> Option<&'static Field> {
    FIELDS.iter().find(|f| f.path == key || f.flat == key)
}

/// The setting and TOML value of one `key=value` (`width=64`, `skips=[2]`,
/// `density="softplus"`; a bare word is taken as a string).
pub(super) fn parse_assignment(
    assignment: &str,
) -> Result<(&'static Field, toml::Value), ConfigError> {
    let Some((key, value)) = assignment.split_once('=') else {
        return Err(ConfigError::new(assignment, "", "expected key=value"));
    };
    let (key, value) = (key.trim(), value.trim());
    let field = field_of(key).ok_or_else(|| unknown(key).with_value(value))?;
    let parse = |v: String| {
        format!("v = {v}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
    };
    let parsed = parse(value.to_owned())
        .or_else(|| parse(format!("{value:?}")))
        .ok_or_else(|| ConfigError::new(key, value, "not a TOML value"))?;
    Ok((field, parsed))
}

/// An unknown key, with the keys there are.
pub(super) fn unknown(key: &str) -> ConfigError {
    let known: Vec<&str> = FIELDS.iter().map(|f| f.flat).collect();
    ConfigError::new(
        key,
        "",
        format!(
            "unknown setting {key:?} (the settings are: {}; each also as section.key, see config.toml)",
            known.join(", ")
        ),
    )
}

/// Sets `path` (`section.key` or `preset`) in a nested table.
pub(super) fn insert(
    table: &mut toml::Table,
    path: &str,
    value: toml::Value,
) -> Result<(), ConfigError> {
    match path.split_once('.') {
        None => {
            table.insert(path.to_owned(), value);
        }
        Some((section, key)) => {
            let entry = table
                .entry(section.to_owned())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            let toml::Value::Table(t) = entry else {
                return Err(ConfigError::new(section, "", "not a section"));
            };
            t.insert(key.to_owned(), value);
        }
    }
    Ok(())
}

/// A table of settings (sectioned, flat, or mixed) as `(field, value)` pairs.
pub(super) fn flatten(
    table: toml::Table,
) -> Result<Vec<(&'static Field, toml::Value)>, ConfigError> {
    let mut out = Vec::new();
    for (k, v) in table {
        match v {
            toml::Value::Table(inner) if field_of(&k).is_none() => {
                for (k2, v2) in inner {
                    let path = format!("{k}.{k2}");
                    let field = FIELDS
                        .iter()
                        .find(|f| f.path == path)
                        .ok_or_else(|| unknown(&path))?;
                    out.push((field, v2));
                }
            }
            v => out.push((field_of(&k).ok_or_else(|| unknown(&k))?, v)),
        }
    }
    Ok(out)
}
