//! `nerf bench`: a sweep at equal steps on a small procedural scene; `--merge`: benches run
//! apart (here, two resolutions) merged into one table and plot, without training; a
//! malformed entry or table is an error naming it.
#![allow(clippy::unwrap_used)]

mod common;

use common::{nerf, ok, s, scene_at};
use nerf_train::{BenchRow, bench_csv};

fn row(minutes: f64, psnr: f64) -> BenchRow {
    BenchRow {
        label: "fast".into(),
        minutes,
        steps: (minutes * 1000.0) as u64,
        samples_per_ray: 10.0,
        psnr,
        ssim: 0.95,
        peak_rss_mib: 500.0,
        rays_per_s: 40_000.0,
        render_s: 0.1,
    }
}

#[test]
fn a_sweep_at_equal_steps_trains_each_value_for_those_steps() {
    let dir = tempfile::tempdir().unwrap();
    let data = scene_at(dir.path(), 16, 6, 1, 1.0);
    let out = dir.path().join("bench");
    ok(&nerf(&[
        "bench",
        "--data",
        &data,
        "--presets",
        "fast",
        "--sweep",
        "width=8,16",
        "--steps",
        "3",
        "--downscale",
        "1",
        "--eval-views",
        "1",
        "--set",
        "rays_per_step=64",
        "--set",
        "eval_every=0",
        "--out",
        &s(&out),
    ]));
    let text = std::fs::read_to_string(out.join("bench.csv")).unwrap();
    let rows = nerf_train::read_bench_csv(&text, "bench.csv", "").unwrap();
    let labels: Vec<&str> = rows.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(labels, ["fast width=8", "fast width=16"], "{text}");
    for (row, folder) in rows
        .iter()
        .zip(["fast_width_8_3steps", "fast_width_16_3steps"])
    {
        assert_eq!(row.steps, 3, "{text}");
        let train: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(folder).join("train.json")).unwrap(),
        )
        .unwrap();
        let minutes = train["seconds"].as_f64().unwrap() / 60.0;
        assert!(
            (row.minutes - minutes).abs() <= 0.005 + 1e-9,
            "{row:?} {train}"
        );
    }
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
    assert!(md.contains("Equal steps"), "{md}");
}

#[test]
fn merged_benches_make_one_table_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
    std::fs::write(&a, bench_csv(&[row(1.0, 28.0), row(2.0, 29.5)])).unwrap();
    std::fs::write(&b, bench_csv(&[row(1.0, 27.0)])).unwrap();
    let out = dir.path().join("merged");
    ok(&nerf(&[
        "bench",
        "--merge",
        &format!("100x100={}", s(&a)),
        "--merge",
        &format!("200x200={}", s(&b)),
        "--out",
        &s(&out),
    ]));
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
    let labels: Vec<&str> = md
        .lines()
        .filter(|l| l.starts_with("| fast"))
        .map(|l| l.split('|').nth(1).unwrap().trim())
        .collect();
    assert_eq!(
        labels,
        ["fast 100x100", "fast 100x100", "fast 200x200"],
        "{md}"
    );
    assert!(md.contains("| 29.500 |"), "{md}");
    let csv = std::fs::read_to_string(out.join("bench.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    let png = image::open(out.join("bench.png")).unwrap();
    assert!(png.width() > 100 && png.height() > 100);
}

#[test]
fn a_bad_merge_entry_names_itself() {
    let dir = tempfile::tempdir().unwrap();
    let not_bench = dir.path().join("other.csv");
    std::fs::write(&not_bench, "a,b\n1,2\n").unwrap();
    let missing = dir.path().join("missing.csv");
    for (entry, wanted) in [
        (s(&not_bench), "expected SUFFIX=PATH".to_string()),
        (
            format!("x={}", s(&missing)),
            format!("cannot read {}", s(&missing)),
        ),
        (
            format!("x={}", s(&not_bench)),
            format!("{}, line 1: not the header", s(&not_bench)),
        ),
    ] {
        let out = nerf(&[
            "bench",
            "--merge",
            &entry,
            "--out",
            &s(&dir.path().join("o")),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{entry}: succeeded");
        assert!(
            err.contains(&wanted) && !err.contains("panicked"),
            "{entry}: {err}"
        );
    }
    assert!(
        !dir.path().join("o").exists(),
        "a failed merge left its folder"
    );
}
