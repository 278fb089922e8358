//! The crate graph of ARCHITECTURE.md, checked against the manifests.
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn workspace_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits inside the workspace")
}

fn manifest(crate_dir: &str) -> toml::Table {
    let path = workspace_root().join(crate_dir).join("Cargo.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The nerf crates a crate depends on (normal dependencies only).
fn nerf_deps(crate_dir: &str) -> BTreeSet<String> {
    manifest(crate_dir)
        .get("dependencies")
        .and_then(|d| d.as_table())
        .map(|t| {
            t.keys()
                .filter(|k| k.starts_with("nerf-"))
                .cloned()
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn crate_graph_is_as_documented() {
    let expected: BTreeMap<&str, &[&str]> = BTreeMap::from([
        ("nerf-pose", &[][..]),
        ("nerf-encoding", &[][..]),
        ("nerf-npy", &[][..]),
        ("nerf-mlp", &["nerf-npy"][..]),
        ("nerf-metrics", &[][..]),
        ("nerf-colmap", &["nerf-npy", "nerf-pose"][..]),
        (
            "nerf-render",
            &["nerf-encoding", "nerf-mlp", "nerf-pose"][..],
        ),
        ("nerf-scene", &["nerf-colmap", "nerf-pose"][..]),
        (
            "nerf-cli",
            &[
                "nerf-colmap",
                "nerf-encoding",
                "nerf-metrics",
                "nerf-mlp",
                "nerf-pose",
                "nerf-render",
                "nerf-scene",
            ][..],
        ),
    ]);
    for (krate, deps) in expected {
        let found = nerf_deps(krate);
        let want: BTreeSet<String> = deps.iter().map(|s| s.to_string()).collect();
        assert_eq!(
            found, want,
            "{krate}: nerf dependencies differ from ARCHITECTURE.md"
        );
    }
}

#[test]
fn only_the_cli_uses_anyhow_and_every_crate_opts_into_workspace_lints() {
    for krate in [
        "nerf-pose",
        "nerf-npy",
        "nerf-colmap",
        "nerf-encoding",
        "nerf-mlp",
        "nerf-render",
        "nerf-metrics",
        "nerf-scene",
        "nerf-cli",
        "tests",
    ] {
        let m = manifest(krate);
        let deps = m
            .get("dependencies")
            .and_then(|d| d.as_table())
            .cloned()
            .unwrap_or_default();
        if krate != "nerf-cli" {
            assert!(
                !deps.contains_key("anyhow"),
                "{krate} depends on anyhow: library crates return typed errors"
            );
        }
        let lints = m
            .get("lints")
            .and_then(|l| l.get("workspace"))
            .and_then(|w| w.as_bool());
        assert_eq!(
            lints,
            Some(true),
            "{krate} does not opt into [workspace.lints]"
        );
    }
}
