//! The report as text: the per-image table, coverage, geometry and findings that `nerf
//! check` prints.

use std::fmt::Write;

use crate::{Report, Severity};

fn fmt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.digits$}"))
}

impl Report {
    /// The per-image table (every image up to `list_all_up_to` images, else the flagged
    /// ones), its legend, the coverage and geometry lines and the findings.
    pub fn table(&self, list_all_up_to: usize) -> String {
        let mut out = String::new();
        let flagged_only = self.per_image.len() > list_all_up_to;
        let _ = writeln!(
            out,
            "{:<28} {:>5} {:>9} {:>6} {:>7} {:>7} {:>7} {:>6} {:>6}  flags",
            "image", "split", "size", "sharp", "stops", "reproj", "max px", "points", "deg"
        );
        for r in self
            .per_image
            .iter()
            .filter(|r| !flagged_only || !r.flags.is_empty())
        {
            let _ = writeln!(
                out,
                "{:<28} {:>5} {:>9} {:>6} {:>7} {:>7} {:>7} {:>6} {:>6}  {}",
                r.name,
                r.split,
                format!("{}x{}", r.width, r.height),
                fmt(r.sharpness_ratio, 2),
                fmt(r.exposure_stops, 2),
                fmt(r.reprojection_mean, 2),
                fmt(r.reprojection_max, 1),
                r.points.map_or("-".into(), |p| p.to_string()),
                fmt(r.nearest_train_deg, 1),
                r.flags.join(",")
            );
        }
        if flagged_only {
            let _ = writeln!(
                out,
                "({} images; only flagged ones listed, all in check.json)",
                self.images
            );
        }
        out.push_str(
            "(sharp: over the median; stops: exposure from the median; reproj: mean error, px; deg: to the nearest training camera)\n",
        );
        if let Some(c) = &self.coverage {
            let _ = writeln!(
                out,
                "coverage: cameras {:.0} degrees apart; the largest uncovered cone is {:.0} degrees (around azimuth {:.0}, elevation {:.0})",
                c.spacing_deg,
                c.largest_gap_deg,
                c.gap_direction.azimuth,
                c.gap_direction.elevation
            );
        }
        let g = &self.geometry;
        let _ = writeln!(
            out,
            "geometry: median baseline {:.3}, near {:.3}, far {:.3}, {} landscape / {} portrait, focal spread {:.1}%",
            g.median_baseline,
            g.near,
            g.far,
            g.landscape,
            g.portrait,
            100.0 * g.focal_spread
        );
        out.push_str(&self.findings(""));
        out
    }

    /// The findings, each with its advice, every line after `prefix`; "verdict: no problem
    /// found" when there is none.
    pub fn findings(&self, prefix: &str) -> String {
        if self.problems.is_empty() {
            return format!("{prefix}verdict: no problem found\n");
        }
        let mut out = String::new();
        for p in &self.problems {
            let level = match p.severity {
                Severity::Warning => "warning",
                Severity::Info => "note",
            };
            let _ = writeln!(out, "{prefix}{level} [{}]: {}", p.code, p.message);
            let _ = writeln!(out, "{prefix}  -> {}", p.advice);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use crate::{CheckInput, CheckOptions, check};
    use nerf_data::{Dataset, Intrinsics, View};
    use nerf_pose::nalgebra::{Point3, Vector3};

    /// Cameras on a ring around the origin, looking at it, without images.
    fn ring(n: usize) -> Dataset {
        let views = (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                View {
                    path: format!("r_{i}.png").into(),
                    c2w: nerf_pose::look_at(
                        &Point3::new(4.0 * a.cos(), 4.0 * a.sin(), 1.0),
                        &Point3::origin(),
                        &Vector3::z(),
                    )
                    .unwrap(),
                    intrinsics: Intrinsics::pinhole(40.0, 40.0, 16.0, 16.0, 32, 32),
                    near: None,
                    far: None,
                }
            })
            .collect();
        Dataset {
            views,
            images: vec![],
            splits: Default::default(),
            near: 2.0,
            far: 6.0,
            background: [1.0; 3],
            transparent: false,
            alphas: vec![],
        }
    }

    #[test]
    fn the_table_lists_every_image_or_only_the_flagged_ones() {
        let data = ring(16);
        let split = data.train_test_split();
        let input = CheckInput {
            data: &data,
            names: (0..16).map(|i| format!("r_{i}.png")).collect(),
            train: split.train,
            test: split.test,
            colmap: None,
            around_centre: true,
        };
        let report = check(&input, &CheckOptions::default());
        let all = report.table(100);
        for i in 0..16 {
            assert!(
                all.contains(&format!("r_{i}.png ")),
                "r_{i} missing:\n{all}"
            );
        }
        assert!(all.contains("coverage: cameras") && all.contains("geometry: median baseline"));
        let flagged = report.table(4);
        let listed = (0..16)
            .filter(|i| flagged.contains(&format!("r_{i}.png ")))
            .count();
        let flags = report
            .per_image
            .iter()
            .filter(|r| !r.flags.is_empty())
            .count();
        assert_eq!(listed, flags, "{flagged}");
        assert!(flagged.contains("(16 images; only flagged ones listed"));
        let findings = report.findings("> ");
        assert!(findings.lines().all(|l| l.starts_with("> ")), "{findings}");
        assert!(all.ends_with(&report.findings("")));
    }
}
