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

/// The crate table of ARCHITECTURE.md itself: crate -> its nerf dependencies, read from the
/// rows `| \`crate\` | owns | \`dep\`, \`dep\` |` (or `none`).
fn documented_graph() -> BTreeMap<String, BTreeSet<String>> {
    let path = workspace_root().join("ARCHITECTURE.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let ticked = |cell: &str| -> Vec<String> {
        cell.split('`')
            .skip(1)
            .step_by(2)
            .filter(|t| t.starts_with("nerf-"))
            .map(str::to_owned)
            .collect()
    };
    let mut graph = BTreeMap::new();
    for line in text
        .lines()
        .skip_while(|l| !l.starts_with("| crate | owns | nerf dependencies |"))
    {
        if !line.starts_with('|') {
            break;
        }
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells.len() < 4 {
            continue;
        }
        let name = cells[1]
            .trim_matches('`')
            .split_whitespace()
            .next()
            .unwrap_or_default();
        let name = if cells[1].starts_with("`tests`") {
            "tests"
        } else {
            name
        };
        if name == "crate" || name.starts_with("---") {
            continue;
        }
        let deps = if cells[3] == "none" {
            BTreeSet::new()
        } else {
            ticked(cells[3]).into_iter().collect()
        };
        graph.insert(name.to_owned(), deps);
    }
    assert!(graph.len() > 5, "{}: no crate table found", path.display());
    graph
}

/// The workspace's members, from the root manifest.
fn members() -> Vec<String> {
    let root: toml::Table = std::fs::read_to_string(workspace_root().join("Cargo.toml"))
        .unwrap()
        .parse()
        .unwrap();
    root["workspace"]["members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_str().unwrap().to_owned())
        .collect()
}

#[test]
fn crate_graph_is_as_documented() {
    let documented = documented_graph();
    for krate in members() {
        let want = documented.get(&krate).unwrap_or_else(|| {
            panic!("{krate} is a workspace member but not in ARCHITECTURE.md's table")
        });
        assert_eq!(
            &nerf_deps(&krate),
            want,
            "{krate}: nerf dependencies differ from ARCHITECTURE.md's table"
        );
    }
    for krate in documented.keys() {
        assert!(
            members().contains(krate),
            "ARCHITECTURE.md lists {krate}, which is no member"
        );
    }
}

#[test]
fn only_the_cli_uses_anyhow_and_every_crate_opts_into_workspace_lints() {
    for krate in members() {
        let krate = krate.as_str();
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
