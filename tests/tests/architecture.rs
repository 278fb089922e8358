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

/// The crate graph of ARCHITECTURE.md itself: crate -> its nerf dependencies, read from
/// each crate's heading (`### \`crate\``) and the line below it (`Depends on \`dep\`, ...`
/// or `Depends on nothing.`).
fn documented_graph() -> BTreeMap<String, BTreeSet<String>> {
    let path = workspace_root().join("ARCHITECTURE.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let ticked = |line: &str| -> Vec<String> {
        line.split('`')
            .skip(1)
            .step_by(2)
            .filter(|t| t.starts_with("nerf-"))
            .map(str::to_owned)
            .collect()
    };
    let mut graph = BTreeMap::new();
    let lines: Vec<&str> = text.lines().collect();
    for (i, line) in lines.iter().enumerate() {
        let Some(heading) = line.strip_prefix("### `") else {
            continue;
        };
        let name = heading.split('`').next().unwrap_or_default().to_owned();
        let deps_line = lines.get(i + 1).copied().unwrap_or_default();
        assert!(
            deps_line.starts_with("Depends on "),
            "{}: the line below {name}'s heading does not say what it depends on: {deps_line:?}",
            path.display()
        );
        let deps = if deps_line.trim() == "Depends on nothing." {
            BTreeSet::new()
        } else {
            ticked(deps_line).into_iter().collect()
        };
        assert!(
            graph.insert(name.clone(), deps).is_none(),
            "{name} is described twice"
        );
    }
    assert!(
        graph.len() > 5,
        "{}: no crate headings found",
        path.display()
    );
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
            panic!("{krate} is a workspace member but has no heading in ARCHITECTURE.md")
        });
        assert_eq!(
            &nerf_deps(&krate),
            want,
            "{krate}: nerf dependencies differ from ARCHITECTURE.md"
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
