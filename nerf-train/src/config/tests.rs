//! The configuration's unit tests.
#![allow(clippy::unwrap_used)]
use super::fields::field_of;
use super::*;

fn leaves(table: &toml::Table) -> usize {
    table
        .values()
        .map(|v| match v {
            toml::Value::Table(t) => leaves(t),
            _ => 1,
        })
        .sum()
}

#[test]
fn every_field_is_documented_and_the_file_reads_back() {
    for config in Preset::ALL.map(Preset::config) {
        let table = toml::Table::try_from(&config).unwrap();
        assert_eq!(leaves(&table), FIELDS.len());
        let text = config.to_documented_toml().unwrap();
        let back: TrainConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, config);
        // A file of the flat layout merges to the same settings.
        let flat: String = FIELDS
            .iter()
            .map(|f| {
                let (s, k) = f.path.split_once('.').unwrap_or(("", f.path));
                let v = if s.is_empty() {
                    &table[k]
                } else {
                    &table[s][k]
                };
                format!("{} = {v}\n", f.flat)
            })
            .collect();
        let merged = TrainConfig::tiny().merge(flat.parse().unwrap()).unwrap();
        assert_eq!(merged, config);
    }
}

#[test]
fn an_occupancy_decay_outside_0_to_1_is_refused() {
    assert!(Preset::Fast.config().set("occupancy.decay=0.8").is_ok());
    for bad in ["0", "-0.1", "1.5", "nan"] {
        let e = Preset::Fast
            .config()
            .set(&format!("occupancy.decay={bad}"))
            .unwrap_err();
        assert!(e.to_string().contains("decay"), "{bad}: {e}");
    }
}

#[test]
fn a_min_alpha_cooldown_sh_degree_or_occupancy_resolution_outside_its_range_is_refused() {
    let fast = || Preset::Fast.config();
    assert!(fast().set("min_alpha=1e-3").is_ok());
    assert!(fast().set("cooldown=0.1").is_ok());
    assert!(fast().set("sh_degree=1").is_ok());
    for (key, bad) in [
        ("min_alpha", "-1e-4"),
        ("min_alpha", "1"),
        ("min_alpha", "nan"),
        ("cooldown", "-0.1"),
        ("cooldown", "1.5"),
        ("cooldown", "inf"),
        ("sh_degree", "0"),
        ("sh_degree", "5"),
        ("occupancy.resolution", "0"),
        ("occupancy.resolution", "257"),
    ] {
        let e = fast().set(&format!("{key}={bad}")).unwrap_err();
        assert!(e.to_string().contains(key), "{key}={bad}: {e}");
    }
}

#[test]
fn overrides_apply_by_path_or_flat_key_and_typos_are_refused() {
    let c = TrainConfig::tiny()
        .set("width=64")
        .unwrap()
        .set("network.density=softplus")
        .unwrap()
        .set("skips = [1]")
        .unwrap()
        .set("occupancy_grid=true")
        .unwrap();
    assert_eq!(
        (c.network.width, c.network.density, c.network.skips.clone()),
        (64, DensityActivation::Softplus, vec![1])
    );
    assert!(c.occupancy.enabled);
    let err = TrainConfig::tiny().set("widht=64").unwrap_err().to_string();
    assert!(err.contains("unknown setting \"widht\""), "{err}");
    let err = TrainConfig::tiny()
        .set("width=\"wide\"")
        .unwrap_err()
        .to_string();
    assert!(err.contains("wrong type"), "{err}");
    assert!(TrainConfig::tiny().set("density=sigmoid").is_err());
    assert!(TrainConfig::tiny().set("width=0").is_err());
    assert!(Preset::from_name("huge").is_err());
}

#[test]
fn settings_that_only_fit_together_are_taken_in_either_order() {
    let sets = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let both = ["network.view_directions=false", "network.appearance=0"];
    // One at a time, the first of these is refused (the codes need the colour branch).
    assert!(TrainConfig::fast().set(both[0]).is_err());
    for order in [both, [both[1], both[0]]] {
        let c = TrainConfig::fast().set_all(&sets(&order)).unwrap();
        assert_eq!(
            (c.network.view_directions, c.network.appearance),
            (false, 0)
        );
    }
    // The later of two values for one key wins, as one --set after another.
    let c = TrainConfig::fast()
        .set_all(&sets(&["width=32", "network.width=48"]))
        .unwrap();
    assert_eq!(c.network.width, 48);
    // A combination still refused quotes every assignment.
    let err = TrainConfig::fast()
        .set_all(&sets(&["view_directions=false", "width=32"]))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("\"view_directions=false\" \"width=32\"") && err.contains("view_directions"),
        "{err}"
    );
    // A malformed one is named alone, and none of the settings applies.
    let err = TrainConfig::fast()
        .set_all(&sets(&["width=32", "widht=64"]))
        .unwrap_err()
        .to_string();
    assert!(err.starts_with("unknown setting \"widht\""), "{err}");
    assert!(TrainConfig::fast().set_all(&[]).is_ok());
}

#[test]
fn random_background_reads_its_names_and_the_old_switch() {
    let get = |v: &str| {
        TrainConfig::tiny()
            .set(&format!("random_background={v}"))
            .map(|c| c.sampling.random_background)
    };
    assert_eq!(get("auto").unwrap(), RandomBackground::Auto);
    assert_eq!(get("on").unwrap(), RandomBackground::On);
    assert_eq!(get("true").unwrap(), RandomBackground::On);
    assert_eq!(get("false").unwrap(), RandomBackground::Off);
    let err = get("maybe").unwrap_err().to_string();
    assert!(err.contains("\"auto\", \"on\" or \"off\""), "{err}");
    // A settings file from before the setting: off.
    let mut table = toml::Table::try_from(Preset::Fast.config()).unwrap();
    table["sampling"]
        .as_table_mut()
        .unwrap()
        .remove("random_background");
    let old: TrainConfig = table.try_into().unwrap();
    assert_eq!(old.sampling.random_background, RandomBackground::Off);
    assert_eq!(
        Preset::Fast.config().sampling.random_background,
        RandomBackground::Auto
    );
}

#[test]
fn random_background_applies_by_the_images_alpha() {
    let mut data = nerf_scene::dataset(&nerf_scene::SceneConfig {
        width: 4,
        height: 4,
        train_views: 1,
        test_views: 0,
        supersample: 1,
        ..Default::default()
    });
    let applies = |d: &nerf_data::Dataset| {
        [
            RandomBackground::Off,
            RandomBackground::Auto,
            RandomBackground::On,
        ]
        .map(|r| r.applies_to(d, true))
    };
    assert_eq!(applies(&data), [false, true, true]);
    // Not for the original network's rays, unless asked.
    assert!(!RandomBackground::Auto.applies_to(&data, false));
    assert!(RandomBackground::On.applies_to(&data, false));
    // Images with alpha whose alpha is not held: their targets could not follow.
    data.alphas.clear();
    assert_eq!(applies(&data), [false, false, false]);
    data.transparent = false;
    assert_eq!(applies(&data), [false, false, true]);
}

#[test]
fn a_resumed_run_changes_only_its_schedule() {
    let c = Preset::Fast
        .config()
        .set_on_resume("learning_rate=2e-3")
        .unwrap()
        .set_on_resume("schedule.eval_every=50")
        .unwrap();
    assert_eq!(c.optimizer.learning_rate, 2e-3);
    assert_eq!(c.schedule.eval_every, 50);
    assert!(RESUMABLE.iter().all(|p| field_of(p).is_some()));
    let err = Preset::Fast
        .config()
        .set_on_resume("width=32")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("keeps its checkpoint's network.width")
            && err.contains("optimizer.learning_rate"),
        "{err}"
    );
    let err = Preset::Fast
        .config()
        .set_on_resume("widht=32")
        .unwrap_err()
        .to_string();
    assert!(err.contains("unknown setting"), "{err}");
}

#[test]
fn flat_json_of_old_checkpoints_reads() {
    let flat = serde_json::json!({
        "preset": "fast", "width": 32, "occupancy_grid": true, "position_encoding": "hash",
        "direction_encoding": "sh", "density": "softplus", "lanes": 2
    });
    let c = TrainConfig::from_flat_json(&flat).unwrap();
    assert_eq!(c.preset, Preset::Fast);
    assert_eq!((c.network.width, c.compute.lanes), (32, 2));
    assert!(TrainConfig::from_flat_json(&serde_json::json!({"bogus": 1})).is_err());
}

#[test]
fn a_checked_configuration_names_the_setting_that_fails() {
    let checked = TrainConfig::fast().check().unwrap();
    assert_eq!(checked.network.width, 64, "it reads as the configuration");
    assert_eq!(checked.into_inner(), TrainConfig::fast());
    let mut bad = TrainConfig::fast();
    bad.occupancy.decay = 1.5;
    let e = bad.check().unwrap_err();
    assert_eq!(
        (e.key.as_str(), e.value.as_str()),
        ("occupancy.decay", "1.5")
    );
    assert_eq!(e.to_string(), "occupancy.decay = 1.5: need 0 < decay <= 1");
}

/// The end of docs/presets-and-config.md, from its marker line, is the settings' own table
/// (regenerate it with `NERF_WRITE_SETTINGS=1 cargo test -p nerf-train --lib settings_page`).
#[test]
fn the_settings_page_is_generated_from_the_declarations() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/presets-and-config.md");
    let marker = "<!-- generated by TrainConfig::settings_markdown";
    let want = TrainConfig::settings_markdown();
    let page = std::fs::read_to_string(&path).unwrap_or_default();
    let (head, marker_line) = match page.find(marker) {
        Some(at) => {
            let end = page[at..].find('\n').map_or(page.len(), |n| at + n + 1);
            (&page[..at], &page[at..end])
        }
        None => ("", ""),
    };
    if std::env::var_os("NERF_WRITE_SETTINGS").is_some() {
        std::fs::write(&path, format!("{head}{marker_line}\n{want}")).unwrap();
    }
    let page = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        !marker_line.is_empty() && page.ends_with(&format!("{marker_line}\n{want}")),
        "{} is out of date (or lost its marker line {marker:?}): regenerate it with NERF_WRITE_SETTINGS=1 cargo test -p nerf-train --lib settings_page",
        path.display()
    );
    assert_eq!(want.lines().count(), FIELDS.len() + 6, "a row per setting");
    assert!(want.contains(
        "| `optimizer.learning_rate` | `learning_rate` | yes | `0.01` | `0.005` | `0.0005` |"
    ));
}
