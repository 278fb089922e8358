//! A configuration's layers: a preset, a TOML file, `key=value` overrides (all of them
//! applied before the result is checked), the overrides a resumed run takes, the flat files
//! of earlier versions, and `config.toml` written with every setting's documentation.

use std::path::Path;

use super::fields::{FIELDS, RESUMABLE, field_of, flatten, insert, parse_assignment, unknown};
use crate::{ConfigError, Field, Preset, TrainConfig, TrainError};

/// The text of `assignments`, quoted, for an error about them together.
fn quoted(assignments: &[String]) -> String {
    let all: Vec<String> = assignments.iter().map(|a| format!("{a:?}")).collect();
    format!("with the overrides {}", all.join(" "))
}

/// `text` as comment lines of at most about 90 characters.
fn comment(text: &str) -> String {
    let mut out = String::new();
    let mut line = String::from("#");
    for word in text.split_whitespace() {
        if line.len() + word.len() > 90 && line.len() > 1 {
            out.push_str(&line);
            out.push('\n');
            line = String::from("#");
        }
        line.push(' ');
        line.push_str(word);
    }
    out.push_str(&line);
    out.push('\n');
    out
}

impl TrainConfig {
    /// [`TrainConfig::set`] for a run that continues from its checkpoint: only the
    /// [`RESUMABLE`] settings may change; the model's shape, its sampling and the data
    /// are the checkpoint's.
    ///
    /// # Errors
    /// [`ConfigError`] naming the setting when it is not resumable, and as
    /// [`TrainConfig::set`].
    pub fn set_on_resume(self, assignment: &str) -> Result<Self, ConfigError> {
        let (key, value) = assignment.split_once('=').unwrap_or((assignment, ""));
        let key = key.trim();
        let field = field_of(key).ok_or_else(|| unknown(key))?;
        if !field.resumable {
            return Err(ConfigError::new(
                field.path,
                value.trim(),
                format!(
                    "a resumed run keeps its checkpoint's {}; it can change only {}",
                    field.path,
                    RESUMABLE.join(", ")
                ),
            ));
        }
        self.set(assignment)
    }

    /// `preset`, then the TOML file `file`, then each `key=value` of `sets`, in that order.
    ///
    /// # Errors
    /// As [`TrainConfig::merge_file`] and [`TrainConfig::set_all`].
    pub fn layered(
        preset: Preset,
        file: Option<&Path>,
        sets: &[String],
    ) -> Result<Self, ConfigError> {
        let mut config = preset.config();
        if let Some(file) = file {
            config = config.merge_file(file)?;
        }
        config.set_all(sets)
    }

    /// Applies every `key=value` of `sets` (as [`TrainConfig::set`], the later of two for
    /// the same key winning), then checks the result once: settings that only fit together
    /// (`view_directions=false` with `appearance=0`) are taken in either order.
    ///
    /// # Errors
    /// [`ConfigError`] for an assignment that is not `key=value`, names no setting or holds
    /// no TOML value; or, quoting all of them, a combination [`TrainConfig::validate`]
    /// refuses.
    pub fn set_all(self, sets: &[String]) -> Result<Self, ConfigError> {
        if sets.is_empty() {
            return Ok(self);
        }
        let overrides = sets
            .iter()
            .map(|a| parse_assignment(a))
            .collect::<Result<Vec<_>, _>>()?;
        self.apply(overrides).map_err(|e| e.within(quoted(sets)))
    }

    /// Applies a TOML file's settings (sectioned as `config.toml`, or flat) over this one.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file: unreadable, not TOML, an unknown key, a wrong type or
    /// a value [`TrainConfig::validate`] refuses.
    pub fn merge_file(self, path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::new(&file, "", format!("cannot read: {e}")))?;
        let table: toml::Table = text
            .parse()
            .map_err(|e| ConfigError::new(&file, "", format!("not a TOML file: {e}")))?;
        self.merge(table)
            .map_err(|e| e.within(format!("in {file}")))
    }

    /// Applies `key=value`: a TOML value (`width=64`, `skips=[2]`, `density="softplus"`; a
    /// bare word is taken as a string) to `section.key` or a key alone.
    ///
    /// # Errors
    /// As [`TrainConfig::set_all`].
    pub fn set(self, assignment: &str) -> Result<Self, ConfigError> {
        self.set_all(&[assignment.to_owned()])
    }

    pub(super) fn merge(self, overrides: toml::Table) -> Result<Self, ConfigError> {
        self.apply(flatten(overrides)?)
    }

    fn apply(self, overrides: Vec<(&'static Field, toml::Value)>) -> Result<Self, ConfigError> {
        let mut table = toml::Table::try_from(&self)
            .map_err(|e| ConfigError::new("", "", format!("cannot serialise the settings: {e}")))?;
        for (field, value) in &overrides {
            insert(&mut table, field.path, value.clone())?;
        }
        let merged: Self = table.try_into().map_err(|e| {
            let keys: Vec<&str> = overrides.iter().map(|(f, _)| f.path).collect();
            ConfigError::new(
                keys.join(", "),
                "",
                format!("wrong type for a setting: {e}"),
            )
        })?;
        merged.validate()?;
        Ok(merged)
    }

    /// A configuration written flat (nerf-rs before sections, in checkpoints' training
    /// state): the keys applied over their preset.
    ///
    /// # Errors
    /// [`TrainError::Config`] for an unknown preset, [`TrainError::Setting`] for a key or
    /// value that does not fit.
    pub fn from_flat_json(value: &serde_json::Value) -> Result<Self, TrainError> {
        let table: toml::Table = toml::Table::try_from(value).map_err(|e| {
            ConfigError::new("", "", format!("the flat settings are not a table: {e}"))
        })?;
        let preset = match table.get("preset").and_then(|p| p.as_str()) {
            Some(name) => Preset::from_name(name)?,
            None => Preset::Tiny,
        };
        Ok(preset.config().merge(table)?)
    }

    /// The configuration as TOML in sections, each setting's documentation above it.
    ///
    /// # Errors
    /// [`ConfigError`] if a setting cannot be written (never for a valid config).
    pub fn to_documented_toml(&self) -> Result<String, ConfigError> {
        let table = toml::Table::try_from(self)
            .map_err(|e| ConfigError::new("", "", format!("cannot serialise the settings: {e}")))?;
        let mut out = String::from(
            "# nerf-rs training configuration. Edit and pass with --config, or override one\n\
             # setting with --set section.key=value (or --set key=value).\n",
        );
        let mut section = "";
        for field in FIELDS.iter() {
            let (sec, key) = field.path.split_once('.').unwrap_or(("", field.path));
            let value = match sec {
                "" => table.get(key),
                s => table.get(s).and_then(|t| t.get(key)),
            }
            .ok_or_else(|| {
                ConfigError::new(field.path, "", "missing from the serialised config")
            })?;
            if sec != section {
                out.push_str(&format!("\n[{sec}]\n"));
                section = sec;
            }
            out.push('\n');
            out.push_str(&comment(&field.text()));
            out.push_str(&format!("{key} = {value}\n"));
        }
        Ok(out)
    }

    /// Every setting as a Markdown table: its `section.key`, flat key, whether a resumed run
    /// may change it, its value in each preset and its documentation, the end of
    /// `docs/presets-and-config.md`.
    pub fn settings_markdown() -> String {
        let tables: Vec<toml::Table> = Preset::ALL
            .iter()
            .map(|p| toml::Table::try_from(p.config()).unwrap_or_default())
            .collect();
        let value = |table: &toml::Table, path: &str| -> String {
            let v = match path.split_once('.') {
                Some((sec, key)) => table.get(sec).and_then(|t| t.get(key)),
                None => table.get(path),
            };
            v.map_or_else(|| "-".into(), |v| format!("`{v}`"))
        };
        let names: Vec<String> = Preset::ALL.iter().map(|p| format!("`{p}`")).collect();
        let mut out = String::from(
            "## Every setting\n\nEvery setting of `nerf train` (`--set section.key=value`, or the flat key; \
             `RUN/config.toml`), generated from the settings' declarations \
             (`TrainConfig::settings_markdown`). A resumed run may change only those marked \
             resumable.\n\n",
        );
        out.push_str(&format!(
            "| setting | flat key | resumable | {} | what it does |\n",
            names.join(" | ")
        ));
        out.push_str(&format!("|{}\n", " --- |".repeat(4 + names.len())));
        for field in FIELDS.iter() {
            let values: Vec<String> = tables.iter().map(|t| value(t, field.path)).collect();
            out.push_str(&format!(
                "| `{}` | `{}` | {} | {} | {} |\n",
                field.path,
                field.flat,
                if field.resumable { "yes" } else { "" },
                values.join(" | "),
                field.text().replace('|', "\\|")
            ));
        }
        out
    }
}
