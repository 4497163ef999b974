//! A run's skill labels on disk, `runs/<run>/skills.bin`, keyed by what produced them: the LMP
//! checkpoint (its update and manifest hash), the dataset (its identity hash) and the label lengths.
//! A file whose key differs (another checkpoint, dataset or `dtamp.skill_interval`) is not used: the
//! skills are labelled again. Layout: `DTSKILL2`, key length (u64 LE), key (UTF-8), min_len, max_len,
//! dim (u64 LE), then the f32 LE table.

use super::checkpoint::fnv1a;
use crate::data::sampler::SkillTable;
use crate::data::store::Meta;
use anyhow::{Context, Result};
use std::path::Path;

const MAGIC: &[u8; 8] = b"DTSKILL2";

/// The identity of a dataset: its generating config, play seed, scene and episode layout.
pub fn dataset_id(meta: &Meta) -> u64 {
    let mut text = format!("{} {} {}\n", meta.seed, meta.scene_id, meta.config);
    for e in &meta.episodes {
        text += &format!("{} {} {}\n", e.index, e.len, e.validation);
    }
    fnv1a(text.as_bytes())
}

/// The key of labels made by the LMP checkpoint `ckpt` (a checkpoint folder with a `manifest.json`)
/// at update `step`, on the dataset `meta`, for window lengths `lo..=hi`.
pub fn key(ckpt: &Path, step: u64, meta: &Meta, lo: usize, hi: usize) -> Result<String> {
    let manifest = ckpt.join("manifest.json");
    let bytes = std::fs::read(&manifest).with_context(|| format!("reading {}", manifest.display()))?;
    Ok(format!(
        "lmp update {step} manifest {:016x}; dataset {:016x}; lengths {lo}..={hi}",
        fnv1a(&bytes),
        dataset_id(meta)
    ))
}

pub fn save(path: &Path, s: &SkillTable, key: &str) -> Result<()> {
    let mut bytes = Vec::with_capacity(48 + key.len() + s.z.len() * 4);
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&(key.len() as u64).to_le_bytes());
    bytes.extend_from_slice(key.as_bytes());
    for v in [s.min_len, s.max_len, s.dim] {
        bytes.extend_from_slice(&(v as u64).to_le_bytes());
    }
    for v in &s.z {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    crate::util::atomic_write(path, &bytes).with_context(|| format!("saving the skill labels {}", path.display()))
}

/// The labels in `path` when they carry `key` and cover `frames` frames; `None` (with a note when a
/// file was there) otherwise.
pub fn load(path: &Path, frames: usize, key: &str) -> Option<SkillTable> {
    let b = std::fs::read(path).ok()?;
    let table = parse(&b, frames, key);
    if table.is_none() {
        println!("note: {} was made by another LMP checkpoint or dataset: labelling again", path.display());
    }
    table
}

fn parse(b: &[u8], frames: usize, key: &str) -> Option<SkillTable> {
    let u64_at = |at: usize| b.get(at..at + 8).map(|s| u64::from_le_bytes(s.try_into().expect("8 bytes")) as usize);
    if b.get(0..8)? != MAGIC {
        return None;
    }
    let klen = u64_at(8)?;
    if b.get(16..16 + klen)? != key.as_bytes() {
        return None;
    }
    let at = 16 + klen;
    let (min_len, max_len, dim) = (u64_at(at)?, u64_at(at + 8)?, u64_at(at + 16)?);
    let z: Vec<f32> = b.get(at + 24..)?.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    (max_len >= min_len && z.len() == frames * (max_len - min_len + 1) * dim).then_some(SkillTable {
        min_len,
        max_len,
        dim,
        z,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_load_only_under_their_own_key() {
        let path = std::env::temp_dir().join(format!("dtamp-skills-{}.bin", std::process::id()));
        let mut s = SkillTable::zeros(3, 15, 16, 2);
        s.z.iter_mut().enumerate().for_each(|(i, v)| *v = i as f32 * 0.5);
        save(&path, &s, "lmp update 10 manifest 1; dataset 2; lengths 15..=16").unwrap();
        let back = load(&path, 3, "lmp update 10 manifest 1; dataset 2; lengths 15..=16").unwrap();
        assert_eq!((back.min_len, back.max_len, back.dim, &back.z), (15, 16, 2, &s.z));
        assert!(load(&path, 3, "lmp update 10 manifest 9; dataset 2; lengths 15..=16").is_none());
        assert!(load(&path, 4, "lmp update 10 manifest 1; dataset 2; lengths 15..=16").is_none());
        std::fs::remove_file(&path).unwrap();
    }
}
