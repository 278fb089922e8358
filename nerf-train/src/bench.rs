//! The speed/accuracy table of `nerf bench`: which configurations to compare (presets, or
//! one setting swept over values) and the measured rows as CSV and Markdown.

use std::path::Path;

use serde::Serialize;

use crate::{Preset, TrainError};

/// One configuration to benchmark: a preset and settings over it.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchVariant {
    /// The row label (`fast`, `fast width=64`).
    pub label: String,
    /// The preset.
    pub preset: Preset,
    /// `key=value` settings over the preset.
    pub set: Vec<String>,
}

/// The variants: each preset with `set`, or with a `sweep` (`field=v1,v2,...`) the first
/// preset once per value.
///
/// # Errors
/// [`TrainError::Config`] for a sweep without `=` or with no preset.
pub fn bench_variants(
    presets: &[Preset],
    sweep: Option<&str>,
    set: &[String],
) -> Result<Vec<BenchVariant>, TrainError> {
    let Some(sweep) = sweep else {
        return Ok(presets
            .iter()
            .map(|&preset| BenchVariant {
                label: preset.to_string(),
                preset,
                set: set.to_vec(),
            })
            .collect());
    };
    let bad = |m: String| TrainError::Config(format!("--sweep {sweep:?}: {m}"));
    let (field, values) = sweep
        .split_once('=')
        .ok_or_else(|| bad("expected field=v1,v2,...".into()))?;
    let preset = *presets.first().ok_or_else(|| bad("no preset".into()))?;
    Ok(values
        .split(',')
        .map(|v| BenchVariant {
            label: format!("{preset} {field}={v}"),
            preset,
            set: set
                .iter()
                .cloned()
                .chain([format!("{field}={v}")])
                .collect(),
        })
        .collect())
}

/// One measured run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchRow {
    /// The variant's label.
    pub label: String,
    /// The training budget.
    pub minutes: f64,
    /// Steps trained.
    pub steps: u64,
    /// Mean samples per ray over the log.
    pub samples_per_ray: f64,
    /// Held-out PSNR, dB.
    pub psnr: f64,
    /// Held-out SSIM.
    pub ssim: f64,
    /// Peak resident memory of training or evaluation, MiB.
    pub peak_rss_mib: f64,
    /// Training rays per second.
    pub rays_per_s: f64,
    /// Render seconds per held-out image.
    pub render_s: f64,
}

impl BenchRow {
    /// The row of the run folder `run` after `nerf train` and `nerf eval` for `budget`
    /// (with a step budget, its minutes are the training minutes the run took): steps and the
    /// held-out numbers from `eval/metrics.json`, rays per second from `train.json`, samples
    /// per ray averaged over `log.csv`.
    ///
    /// # Errors
    /// [`TrainError::Data`] naming a summary that is missing or does not read.
    pub fn read(
        label: &str,
        budget: BenchBudget,
        run: &Path,
        peak_rss_mib: f64,
    ) -> Result<Self, TrainError> {
        let json = |name: &str| -> Result<serde_json::Value, TrainError> {
            let path = run.join(name);
            let bad =
                |e: &dyn std::fmt::Display| TrainError::Data(format!("{}: {e}", path.display()));
            let text = std::fs::read_to_string(&path).map_err(|e| bad(&e))?;
            serde_json::from_str(&text).map_err(|e| bad(&e))
        };
        let (train, metrics) = (json("train.json")?, json("eval/metrics.json")?);
        let number = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
        let log = crate::read_log(&run.join("log.csv"));
        let spr = log.iter().map(|r| r.samples_per_ray).sum::<f64>() / log.len() as f64;
        let minutes = match budget {
            BenchBudget::Minutes(m) => m,
            // Rounded as the table shows it: the training minutes this run took.
            BenchBudget::Steps(_) => (number(&train["seconds"]) / 60.0 * 100.0).round() / 100.0,
        };
        Ok(Self {
            label: label.to_owned(),
            minutes,
            steps: metrics["steps"].as_u64().unwrap_or(0),
            samples_per_ray: spr,
            psnr: number(&metrics["mean_psnr"]),
            ssim: number(&metrics["mean_ssim"]),
            peak_rss_mib,
            rays_per_s: number(&train["rays_per_second"]),
            render_s: number(&metrics["seconds_per_image"]),
        })
    }

    /// The cells, formatted with `psnr_digits` and `ssim_digits` decimals.
    /// The number of cells of a row, in [`bench_csv`] and [`bench_markdown`].
    const COLUMNS: usize = 9;

    fn cells(
        &self,
        psnr_digits: usize,
        ssim_digits: usize,
        render_digits: usize,
    ) -> [String; Self::COLUMNS] {
        [
            self.label.clone(),
            self.minutes.to_string(),
            self.steps.to_string(),
            format!("{:.1}", self.samples_per_ray),
            format!("{:.psnr_digits$}", self.psnr),
            format!("{:.ssim_digits$}", self.ssim),
            format!("{:.0}", self.peak_rss_mib),
            format!("{:.0}", self.rays_per_s),
            format!("{:.render_digits$}", self.render_s),
        ]
    }
}

/// `bench.csv`: a header and one line per row.
pub fn bench_csv(rows: &[BenchRow]) -> String {
    let mut csv = String::from(
        "preset,minutes,steps,samples_per_ray,heldout_psnr,ssim,peak_rss_mib,rays_per_s,render_s_per_image\n",
    );
    for r in rows {
        csv.push_str(&r.cells(3, 4, 3).join(","));
        csv.push('\n');
    }
    csv
}

/// The rows of a `bench.csv` that [`bench_csv`] wrote (as rounded there), each label with
/// ` suffix` appended when `suffix` is not empty, so that benches run apart (another
/// resolution, another machine) can be merged into one table and plot.
///
/// # Errors
/// [`TrainError::Data`] naming `source` and the line: another header, a wrong number of
/// cells or a cell that is not a number.
pub fn read_bench_csv(text: &str, source: &str, suffix: &str) -> Result<Vec<BenchRow>, TrainError> {
    let bad = |line: usize, m: String| TrainError::Data(format!("{source}, line {line}: {m}"));
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let header = bench_csv(&[]);
    match lines.next() {
        Some((_, h)) if h == header.trim_end() => {}
        Some((i, h)) => {
            return Err(bad(
                i + 1,
                format!("not the header of a nerf bench table: {h:?}"),
            ));
        }
        None => return Err(bad(1, "empty: no header".into())),
    }
    lines
        .map(|(i, line)| {
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            if cells.len() != BenchRow::COLUMNS {
                return Err(bad(
                    i + 1,
                    format!(
                        "{} cells where the header has {}",
                        cells.len(),
                        BenchRow::COLUMNS
                    ),
                ));
            }
            let number = |k: usize| {
                cells[k].parse::<f64>().map_err(|_| {
                    bad(
                        i + 1,
                        format!("cell {} is not a number: {:?}", k + 1, cells[k]),
                    )
                })
            };
            let steps = cells[2]
                .parse::<u64>()
                .map_err(|_| bad(i + 1, format!("cell 3 is not a step count: {:?}", cells[2])))?;
            let label = match suffix {
                "" => cells[0].to_owned(),
                s => format!("{} {s}", cells[0]),
            };
            Ok(BenchRow {
                label,
                minutes: number(1)?,
                steps,
                samples_per_ray: number(3)?,
                psnr: number(4)?,
                ssim: number(5)?,
                peak_rss_mib: number(6)?,
                rays_per_s: number(7)?,
                render_s: number(8)?,
            })
        })
        .collect()
}

/// `bench.md`: `caption`, then a Markdown table of the rows.
pub fn bench_markdown(caption: &str, rows: &[BenchRow]) -> String {
    markdown(caption, rows, (2, 3, 2))
}

/// [`bench_markdown`] with the decimals of [`bench_csv`]: for rows read back from a CSV
/// ([`read_bench_csv`]), which are rounded already and would round a second time.
pub fn bench_markdown_as_read(caption: &str, rows: &[BenchRow]) -> String {
    markdown(caption, rows, (3, 4, 3))
}

fn markdown(caption: &str, rows: &[BenchRow], (p, s, r): (usize, usize, usize)) -> String {
    let mut md = format!(
        "{caption}\n\n\
         | preset | minutes | steps | samples/ray | PSNR (dB) | SSIM | peak RSS (MiB) | train rays/s | render s/image |\n\
         | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    );
    for row in rows {
        md.push_str(&format!("| {} |\n", row.cells(p, s, r).join(" | ")));
    }
    md
}

/// How long each run of a bench trains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BenchBudget {
    /// Training minutes (the speed/accuracy trade).
    Minutes(f64),
    /// Training steps (what a setting buys at equal work; the table's minutes are then the
    /// training minutes the run took).
    Steps(u64),
}

impl BenchBudget {
    /// The `nerf train` option and its value.
    fn train_option(self) -> [String; 2] {
        match self {
            Self::Minutes(m) => ["--minutes".into(), m.to_string()],
            Self::Steps(s) => ["--steps".into(), s.to_string()],
        }
    }

    /// A short name for the run folder (`2min`, `1500steps`).
    pub fn name(self) -> String {
        match self {
            Self::Minutes(m) => format!("{m}min"),
            Self::Steps(s) => format!("{s}steps"),
        }
    }
}

impl std::fmt::Display for BenchBudget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Minutes(m) => write!(f, "{m} min"),
            Self::Steps(s) => write!(f, "{s} steps"),
        }
    }
}

impl BenchVariant {
    /// The arguments of `nerf train` for this variant: its preset and settings, trained on
    /// `data` into `out` for `budget` at `downscale` from `seed`.
    pub fn train_args(
        &self,
        data: &Path,
        out: &Path,
        budget: BenchBudget,
        downscale: u32,
        seed: u64,
    ) -> Vec<String> {
        let mut args: Vec<String> = [
            "train",
            "--data",
            &data.display().to_string(),
            "--out",
            &out.display().to_string(),
            "--preset",
            self.preset.name(),
            "--downscale",
            &downscale.to_string(),
            "--seed",
            &seed.to_string(),
        ]
        .map(String::from)
        .to_vec();
        args.extend(budget.train_option());
        for s in &self.set {
            args.extend(["--set".to_string(), s.clone()]);
        }
        args
    }
}

/// Runs `command` to its end, its stdout collected and its peak resident memory (VmHWM,
/// read from `/proc` every 200 ms, so on Linux) in MiB: a bench's run measured alone.
///
/// # Errors
/// [`TrainError::Data`] when it cannot start or fails.
pub fn run_measuring_memory(
    mut command: std::process::Command,
) -> Result<(String, f64), TrainError> {
    let what = format!("{command:?}");
    let failed = |m: String| TrainError::Data(format!("{what}: {m}"));
    let mut child = command
        .stdout(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| failed(format!("cannot start: {e}")))?;
    let status_path = format!("/proc/{}/status", child.id());
    let mut stdout = child
        .stdout
        .take()
        .ok_or_else(|| failed("no stdout".into()))?;
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stdout, &mut s);
        s
    });
    let mut peak_kib = 0.0_f64;
    loop {
        if let Ok(text) = std::fs::read_to_string(&status_path)
            && let Some(line) = text.lines().find(|l| l.starts_with("VmHWM:"))
            && let Some(v) = line.split_whitespace().nth(1).and_then(|v| v.parse().ok())
        {
            peak_kib = peak_kib.max(v);
        }
        if let Some(status) = child.try_wait().map_err(|e| failed(e.to_string()))? {
            if !status.success() {
                return Err(failed(format!("failed ({status})")));
            }
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    Ok((reader.join().unwrap_or_default(), peak_kib / 1024.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sweep_makes_one_variant_per_value() {
        let set = vec!["lanes=2".to_string()];
        let v = bench_variants(&[Preset::Fast, Preset::Tiny], Some("width=32,64"), &set).unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[1].label, "fast width=64");
        assert_eq!(v[1].set, ["lanes=2", "width=64"]);
        assert_eq!(
            bench_variants(&[Preset::Tiny], None, &set).unwrap()[0].label,
            "tiny"
        );
        assert!(bench_variants(&[Preset::Tiny], Some("width"), &set).is_err());
        assert!(bench_variants(&[], Some("width=1"), &set).is_err());
    }

    #[test]
    fn a_budget_is_minutes_or_steps_in_the_train_command_and_the_folder_name() {
        let v = &bench_variants(&[Preset::Fast], None, &["width=32".into()]).unwrap()[0];
        let args = |b| v.train_args(Path::new("d"), Path::new("o"), b, 4, 1);
        let minutes = args(BenchBudget::Minutes(2.5));
        let steps = args(BenchBudget::Steps(1500));
        let after = |a: &[String], k: &str| a.iter().position(|x| x == k).map(|i| a[i + 1].clone());
        assert_eq!(after(&minutes, "--minutes").as_deref(), Some("2.5"));
        assert_eq!(after(&minutes, "--steps"), None);
        assert_eq!(after(&steps, "--steps").as_deref(), Some("1500"));
        assert_eq!(after(&steps, "--minutes"), None);
        assert_eq!(after(&steps, "--set").as_deref(), Some("width=32"));
        assert_eq!(BenchBudget::Steps(1500).name(), "1500steps");
        assert_eq!(BenchBudget::Minutes(2.5).name(), "2.5min");
    }

    #[test]
    fn tables_have_a_line_per_row() {
        let row = BenchRow {
            label: "tiny".into(),
            minutes: 1.0,
            steps: 10,
            samples_per_ray: 64.0,
            psnr: 20.123_456,
            ssim: 0.812_345,
            peak_rss_mib: 100.4,
            rays_per_s: 5000.0,
            render_s: 0.25,
        };
        let csv = bench_csv(&[row.clone(), row.clone()]);
        assert_eq!(csv.lines().count(), 3);
        assert_eq!(
            csv.lines().nth(1),
            Some("tiny,1,10,64.0,20.123,0.8123,100,5000,0.250")
        );
        let back = read_bench_csv(&csv, "bench.csv", "100x100").unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].label, "tiny 100x100");
        assert_eq!(
            (back[0].minutes, back[0].steps, back[0].psnr, back[0].ssim),
            (1.0, 10, 20.123, 0.8123)
        );
        assert_eq!(
            bench_csv(&back[..1]).lines().nth(1),
            csv.lines()
                .nth(1)
                .map(|l| l.replacen("tiny", "tiny 100x100", 1))
                .as_deref()
        );
        assert!(bench_markdown_as_read("c", &back[..1]).ends_with(
            "| tiny 100x100 | 1 | 10 | 64.0 | 20.123 | 0.8123 | 100 | 5000 | 0.250 |\n"
        ));
        let md = bench_markdown("caption", &[row]);
        assert!(
            md.ends_with("| tiny | 1 | 10 | 64.0 | 20.12 | 0.812 | 100 | 5000 | 0.25 |\n"),
            "{md}"
        );
    }

    #[test]
    fn a_table_that_is_not_a_bench_is_refused_with_its_line() {
        let header = bench_csv(&[]);
        for (text, wanted) in [
            (String::new(), "line 1: empty"),
            ("a,b\n1,2\n".to_string(), "line 1: not the header"),
            (format!("{header}tiny,1,10\n"), "line 2: 3 cells"),
            (
                format!("{header}tiny,1,ten,64,20,0.8,100,5000,0.25\n"),
                "line 2: cell 3",
            ),
            (
                format!("{header}\ntiny,1,10,64,x,0.8,100,5000,0.25\n"),
                "line 3: cell 5",
            ),
        ] {
            let e = read_bench_csv(&text, "b.csv", "").unwrap_err().to_string();
            assert!(e.contains("b.csv") && e.contains(wanted), "{text:?}: {e}");
        }
    }
}
