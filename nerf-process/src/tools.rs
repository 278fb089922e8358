//! The programs a capture is made with: COLMAP, ffmpeg and ffprobe, found before any work,
//! with the option names the installed COLMAP version understands.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};

use crate::{ProcessError, Stage};

/// How many of a failed program's last lines an error quotes.
const TAIL_LINES: usize = 15;

/// The COLMAP program: its path, version and the options each command accepts.
#[derive(Debug, Clone)]
pub struct Colmap {
    /// The binary.
    pub path: PathBuf,
    /// The first line of `colmap -h` naming COLMAP (e.g. `COLMAP 3.8 -- ...`).
    pub version: String,
    options: BTreeMap<String, BTreeSet<String>>,
}

impl Colmap {
    /// Finds COLMAP at `path` (a name on `PATH` or a file) and reads its version.
    ///
    /// # Errors
    /// [`ProcessError::MissingProgram`] when it does not run.
    pub fn find(path: &Path) -> Result<Self, ProcessError> {
        let output = headless(Command::new(path))
            .arg("-h")
            .stdin(Stdio::null())
            .output()
            .map_err(|e| missing(path, "colmap", &e.to_string(), ", or pass --colmap PATH"))?;
        let text = String::from_utf8_lossy(&output.stdout).into_owned()
            + &String::from_utf8_lossy(&output.stderr);
        let Some(version) = text.lines().find(|l| l.contains("COLMAP")) else {
            return Err(missing(
                path,
                "colmap",
                "it runs but does not say it is COLMAP",
                ", or pass --colmap PATH",
            ));
        };
        Ok(Self {
            path: path.into(),
            version: version.trim().to_string(),
            options: BTreeMap::new(),
        })
    }

    /// The options `command` accepts (`--Name` tokens of `colmap COMMAND -h`), read once.
    ///
    /// # Errors
    /// [`ProcessError::MissingProgram`] when COLMAP no longer runs.
    pub fn options(&mut self, command: &str) -> Result<&BTreeSet<String>, ProcessError> {
        if !self.options.contains_key(command) {
            let output = headless(Command::new(&self.path))
                .args([command, "-h"])
                .stdin(Stdio::null())
                .output()
                .map_err(|e| missing(&self.path, "colmap", &e.to_string(), ""))?;
            let text = String::from_utf8_lossy(&output.stdout).into_owned()
                + &String::from_utf8_lossy(&output.stderr);
            self.options
                .insert(command.to_string(), parse_options(&text));
        }
        Ok(&self.options[command])
    }

    /// The first of `names` (newest first) that `command` accepts: COLMAP renamed options
    /// between versions (3.13 moved `SiftExtraction.use_gpu` to `FeatureExtraction.use_gpu`).
    ///
    /// # Errors
    /// As [`Colmap::options`].
    pub fn option(
        &mut self,
        command: &str,
        names: &[&'static str],
    ) -> Result<Option<&'static str>, ProcessError> {
        let accepted = self.options(command)?;
        Ok(names.iter().copied().find(|n| accepted.contains(*n)))
    }
}

/// The `--Name` option names in a program's help text.
pub fn parse_options(help: &str) -> BTreeSet<String> {
    help.split_whitespace()
        .filter_map(|w| w.strip_prefix("--"))
        .map(|w| {
            w.split(['=', ',', '[', ']'])
                .next()
                .unwrap_or(w)
                .to_string()
        })
        .filter(|w| !w.is_empty())
        .collect()
}

/// ffmpeg and ffprobe.
#[derive(Debug, Clone)]
pub struct Ffmpeg {
    /// ffmpeg's binary.
    pub ffmpeg: PathBuf,
    /// ffprobe's binary.
    pub ffprobe: PathBuf,
    /// The first line of `ffmpeg -version`.
    pub version: String,
}

impl Ffmpeg {
    /// Finds both programs.
    ///
    /// # Errors
    /// [`ProcessError::MissingProgram`] naming Debian's `ffmpeg` package.
    pub fn find(ffmpeg: &Path, ffprobe: &Path) -> Result<Self, ProcessError> {
        let mut version = String::new();
        for program in [ffmpeg, ffprobe] {
            let output = Command::new(program)
                .arg("-version")
                .stdin(Stdio::null())
                .output()
                .map_err(|e| missing(program, "ffmpeg", &e.to_string(), ""))?;
            if !output.status.success() {
                return Err(missing(program, "ffmpeg", "`-version` failed", ""));
            }
            if version.is_empty() {
                let text = String::from_utf8_lossy(&output.stdout);
                version = text.lines().next().unwrap_or_default().trim().to_string();
            }
        }
        Ok(Self {
            ffmpeg: ffmpeg.into(),
            ffprobe: ffprobe.into(),
            version,
        })
    }
}

fn missing(path: &Path, package: &'static str, why: &str, hint: &'static str) -> ProcessError {
    let why = if why.contains("os error 2") {
        "no such program"
    } else {
        why
    };
    ProcessError::MissingProgram {
        program: path.display().to_string(),
        why: why.to_string(),
        package,
        hint,
    }
}

/// COLMAP without a display and without a GPU: Qt renders off-screen.
pub(crate) fn headless(mut command: Command) -> Command {
    command.env("QT_QPA_PLATFORM", "offscreen");
    command
}

/// The log every COLMAP command appends its whole output to (`colmap.log`).
#[derive(Debug, Clone)]
pub struct Log {
    path: PathBuf,
    file: Arc<Mutex<std::fs::File>>,
}

impl Log {
    /// Opens `path` for appending.
    ///
    /// # Errors
    /// [`ProcessError::Io`].
    pub fn open(path: &Path) -> Result<Self, ProcessError> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| ProcessError::io(path, e))?;
        Ok(Self {
            path: path.into(),
            file: Arc::new(Mutex::new(file)),
        })
    }

    /// The log file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends a line.
    pub fn line(&self, line: &str) {
        if let Ok(mut f) = self.file.lock() {
            // The log is a record for the user; a full disk shows up in the next stage.
            let _ = writeln!(f, "{line}");
        }
    }
}

/// Runs `command`, appending its output to `log` and handing each line of it to `each`;
/// fails with the stage, the log's last lines and `advice` when it exits with an error.
pub(crate) fn run_logged(
    mut command: Command,
    stage: Stage,
    log: &Log,
    advice: &str,
    each: &mut dyn FnMut(&str),
) -> Result<Vec<String>, ProcessError> {
    log.line(&format!("$ {}", describe(&command)));
    let mut child = command
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| ProcessError::Stage {
            stage,
            message: format!(
                "could not start {}: {e}",
                command.get_program().to_string_lossy()
            ),
            log: log.path().into(),
            tail: String::new(),
            advice: advice.into(),
        })?;
    let tail = Arc::new(Mutex::new(std::collections::VecDeque::new()));
    let keep = |tail: &Mutex<std::collections::VecDeque<String>>, line: &str| {
        if let Ok(mut t) = tail.lock() {
            t.push_back(line.to_string());
            if t.len() > TAIL_LINES {
                t.pop_front();
            }
        }
    };
    let stderr = child.stderr.take().map(|err| {
        let (log, tail) = (log.clone(), Arc::clone(&tail));
        std::thread::spawn(move || {
            let mut lines = Vec::new();
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                log.line(&line);
                keep(&tail, &line);
                lines.push(line);
            }
            lines
        })
    });
    let mut lines = Vec::new();
    if let Some(out) = child.stdout.take() {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            log.line(&line);
            keep(&tail, &line);
            each(&line);
            lines.push(line);
        }
    }
    if let Some(handle) = stderr
        && let Ok(err_lines) = handle.join()
    {
        for line in &err_lines {
            each(line);
        }
        lines.extend(err_lines);
    }
    let status = child.wait().map_err(|e| ProcessError::io(log.path(), e))?;
    if status.success() {
        return Ok(lines);
    }
    let tail = tail
        .lock()
        .map(|t| {
            t.iter()
                .map(|l| format!("  {l}"))
                .collect::<Vec<_>>()
                .join("\n")
        })
        .unwrap_or_default();
    Err(ProcessError::Stage {
        stage,
        message: format!(
            "{} exited with {status}",
            command.get_program().to_string_lossy()
        ),
        log: log.path().into(),
        tail,
        advice: advice.into(),
    })
}

/// A command as a shell line, for the log and the record.
pub(crate) fn describe(command: &Command) -> String {
    std::iter::once(command.get_program())
        .chain(command.get_args())
        .map(|a| a.to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_are_read_from_help_text() {
        let help = "  -h [ --help ] \n  --database_path arg\n  --SiftExtraction.use_gpu arg (=1)\n  --FeatureExtraction.num_threads=4\n";
        let o = parse_options(help);
        assert!(o.contains("database_path"));
        assert!(o.contains("SiftExtraction.use_gpu"));
        assert!(o.contains("FeatureExtraction.num_threads"));
        assert!(o.contains("help"));
        assert!(!o.contains("arg"));
    }
}
