//! Crash safety: `nerf train` killed with SIGKILL at random moments (many of them inside a
//! checkpoint write) always resumes from its last complete checkpoint; a half-written file
//! is never accepted.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};

mod common;
use common::s;

/// The step and restart count recorded in a checkpoint, or `None` when it does not load.
fn recorded_step(path: &Path) -> Option<(u64, u64)> {
    let ckpt = nerf_mlp::load_checkpoint::<f32>(path).ok()?;
    let meta: serde_json::Value = serde_json::from_str(&ckpt.metadata).unwrap();
    Some((
        meta["train"]["step"].as_u64().unwrap(),
        meta["train"]["restarts"].as_u64().unwrap(),
    ))
}

/// Temporary checkpoint files a killed writer left in `dir`.
fn temporaries(dir: &Path) -> Vec<std::path::PathBuf> {
    std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with(".checkpoint.npz.tmp-"))
                })
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn sigkill_at_random_moments_always_resumes_from_the_last_complete_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let scene =
        std::path::PathBuf::from(common::scene_at(&tmp.path().join("scene"), 24, 12, 2, 1.0));
    let run = tmp.path().join("run");
    let ckpt = run.join("checkpoint.npz");
    // The fast preset's hash table makes a checkpoint of ~50 MB: written at every step, the
    // writes take most of the time, so many kills land inside one.
    let settings = [
        "--preset",
        "fast",
        "--set",
        "rays_per_step=128",
        "--set",
        "checkpoint_every=1",
        "--set",
        "eval_every=0",
        "--set",
        "log_every=1",
        "--steps",
        "100000",
    ];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20261215);
    let mut last: Option<(u64, u64)> = None;
    let (mut during_write, mut resumed) = (0, 0);
    for kill in 0..20 {
        let resume = ckpt.is_file();
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_nerf"));
        cmd.args(["train", "--data", &s(&scene), "--out", &s(&run)])
            .args(settings)
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        if resume {
            cmd.arg("--resume");
        }
        let mut child = cmd.spawn().unwrap();
        let (tx, rx) = mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        // Wait for the run to say where it starts, then kill it after a random time.
        let start = Instant::now();
        let mut started_at = None;
        while started_at.is_none() && start.elapsed() < Duration::from_secs(60) {
            if let Ok(line) = rx.recv_timeout(Duration::from_millis(50)) {
                if let Some(rest) = line.strip_prefix("resuming from step ") {
                    let step: u64 = rest.split_whitespace().next().unwrap().parse().unwrap();
                    let expected = last.expect("resumed without a checkpoint");
                    assert_eq!(
                        step, expected.0,
                        "kill {kill}: resumed from step {step}, the last complete checkpoint holds step {}",
                        expected.0
                    );
                    resumed += 1;
                    started_at = Some(Instant::now());
                } else if line.starts_with("training ") {
                    assert!(!resume, "kill {kill}: a resume started afresh: {line}");
                    started_at = Some(Instant::now());
                } else if line.starts_with("error") {
                    panic!("kill {kill}: {line}");
                }
            }
        }
        assert!(started_at.is_some(), "kill {kill}: the run never started");
        std::thread::sleep(Duration::from_millis(rng.random_range(100..2500)));
        child.kill().unwrap(); // SIGKILL on Unix
        child.wait().unwrap();
        reader.join().unwrap();
        if !temporaries(&run).is_empty() {
            during_write += 1;
        }
        // The checkpoint in place is always a complete one, never older than before.
        if ckpt.is_file() {
            let now = recorded_step(&ckpt)
                .unwrap_or_else(|| panic!("kill {kill}: the checkpoint in place does not load"));
            if let Some(before) = last {
                assert!(
                    now >= before,
                    "kill {kill}: checkpoint went back from {before:?} to {now:?}"
                );
            }
            last = Some(now);
        }
        // A temporary left behind is either refused (killed mid-write) or a whole newer
        // checkpoint (killed between its sync and its rename); --resume reads neither.
        for t in temporaries(&run) {
            if let Some(step) = recorded_step(&t) {
                assert!(
                    last.is_none_or(|l| step > l),
                    "kill {kill}: {} parses but is not newer ({step:?} vs {last:?})",
                    t.display()
                );
            }
        }
    }
    let (step, _) = last.expect("no checkpoint was ever written");
    assert!(step > 0);
    assert!(resumed >= 15, "only {resumed} of 20 runs resumed");
    assert!(during_write > 0, "no kill landed inside a checkpoint write");
    eprintln!(
        "20 kills: {resumed} resumed, {during_write} inside a checkpoint write, last step {step}"
    );
}
