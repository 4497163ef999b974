//! `<dataset>/collect.json`: what a collection was started with (its play seed and the `[sim]`,
//! `[render]` and `[collect]` tables, worker count aside), written before the first episode, so that
//! `collect --resume` (and `calvin-train` finishing an interrupted collection) continues only the same
//! collection: another seed or config would mix episodes and rebuild `dataset.h5` from a guess.

use crate::config::Config;
use anyhow::{Context, Result, bail};
use std::path::Path;

pub const MANIFEST_FILE: &str = "collect.json";

/// The manifest of a collection of `cfg` with play seed `seed`.
fn manifest(cfg: &Config, seed: u64) -> Result<toml::Table> {
    let mut collect = cfg.collect.clone();
    collect.workers = 0; // episodes are seeded one by one: the worker count does not change them
    let mut t = toml::Table::new();
    t.insert("seed".into(), toml::Value::Integer(seed as i64));
    t.insert("sim".into(), toml::Value::try_from(&cfg.sim)?);
    t.insert("render".into(), toml::Value::try_from(&cfg.render)?);
    t.insert("collect".into(), toml::Value::try_from(&collect)?);
    Ok(t)
}

/// Writes the manifest of a new collection into `dir`.
pub fn write(dir: &Path, cfg: &Config, seed: u64) -> Result<()> {
    let json = serde_json::to_string_pretty(&manifest(cfg, seed)?)?;
    crate::util::atomic_write(&dir.join(MANIFEST_FILE), json.as_bytes())
}

/// Refuses to continue the collection in `dir` with another seed or config (naming the first field
/// that differs); a collection from before manifests is continued with a warning.
pub fn check_resume(dir: &Path, cfg: &Config, seed: u64) -> Result<()> {
    let path = dir.join(MANIFEST_FILE);
    let Ok(text) = std::fs::read_to_string(&path) else {
        eprintln!("warning: {} is missing: the seed and config of the collection cannot be checked", path.display());
        return write(dir, cfg, seed);
    };
    let theirs: toml::Table = serde_json::from_str(&text).with_context(|| format!("reading {}", path.display()))?;
    let ours = manifest(cfg, seed)?;
    if let Some((field, a, b)) = first_difference("", &toml::Value::Table(theirs), &toml::Value::Table(ours)) {
        bail!(
            "{}: this collection was started with {field} = {a}, the resumed one has {b}; resume it with the \
             same --seed and config, or collect into another --out",
            path.display()
        );
    }
    Ok(())
}

/// The first (dotted) key whose values differ, with both values.
fn first_difference(prefix: &str, a: &toml::Value, b: &toml::Value) -> Option<(String, String, String)> {
    match (a, b) {
        (toml::Value::Table(x), toml::Value::Table(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().find_map(|k| {
                let name = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) => first_difference(&name, p, q),
                    (p, q) => Some((name, show(p), show(q))),
                }
            })
        }
        _ if a == b => None,
        // Integers written as floats by JSON round trips compare by value.
        (toml::Value::Float(x), toml::Value::Integer(y)) | (toml::Value::Integer(y), toml::Value::Float(x))
            if *x == *y as f64 =>
        {
            None
        }
        _ => Some((prefix.to_string(), a.to_string(), b.to_string())),
    }
}

fn show(v: Option<&toml::Value>) -> String {
    v.map_or_else(|| "(absent)".to_string(), |v| v.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resume_with_another_seed_or_config_is_refused() {
        let dir = std::env::temp_dir().join(format!("dtamp-manifest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = Config::default_cpu();
        write(&dir, &cfg, 3).unwrap();
        check_resume(&dir, &cfg, 3).unwrap();
        let mut more_workers = cfg.clone();
        more_workers.collect.workers = 7;
        check_resume(&dir, &more_workers, 3).unwrap();
        let err = check_resume(&dir, &cfg, 4).unwrap_err().to_string();
        assert!(err.contains("seed = 3") && err.contains("has 4"), "{err}");
        let mut other = cfg.clone();
        other.collect.episode_frames += 1;
        let err = check_resume(&dir, &other, 3).unwrap_err().to_string();
        assert!(err.contains("collect.episode_frames"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
