//! Training samplers: Δ bounds, episode limits, padding, skill lookup, determinism, prefetching.

use dtamp::data::augment::AugmentConfig;
use dtamp::data::features::ROBOT_FEATURES as ROBOT_OBS_DIM;
use dtamp::data::sampler::{ActionSource, PlayData, Prefetcher, STATE_DIM, Sampler, SamplerConfig, SkillTable};
use std::sync::Arc;

/// Synthetic play data: episodes of the given lengths; every pixel of frame f is f mod 256, every
/// action's first component is f.
fn data(lens: &[usize], size: usize) -> PlayData {
    let mut d = PlayData { size, images: vec![], rel_actions: vec![], states: vec![], episodes: vec![] };
    for &l in lens {
        d.episodes.push((d.frames(), l));
        for _ in 0..l {
            let f = d.frames();
            d.images.extend(std::iter::repeat_n((f % 256) as u8, size * size * 3));
            d.rel_actions.push([f as f32, 0.5, -0.5, 0.1, 0.2, 0.3, if f.is_multiple_of(2) { 1.0 } else { -1.0 }]);
            let mut s = [0f32; STATE_DIM];
            s[0] = f as f32;
            s[1] = 3.0;
            d.states.push(s);
        }
    }
    d
}

fn cfg(rgb: bool) -> SamplerConfig {
    SamplerConfig {
        batch: 6,
        horizon: 16,
        min_interval: 8,
        max_interval: 16,
        lmp_min_len: 8,
        lmp_max_len: 16,
        augment: AugmentConfig::NONE,
        per_sample: false,
        rgb,
    }
}

#[test]
fn dtamp_sequences_respect_delta_bounds_and_episode_limits() {
    let d = Arc::new(data(&[130, 400, 100, 260], 8));
    let episodes = d.episodes.clone();
    let mut s = Sampler::new(Arc::clone(&d), cfg(false), 3).unwrap();
    let mut deltas = std::collections::BTreeSet::new();
    for _ in 0..60 {
        let b = s.next_dtamp(&ActionSource::Raw);
        for i in 0..b.b {
            let f = &b.frames[i * 16..(i + 1) * 16];
            let (start, len) = *episodes.iter().find(|&&(st, l)| f[0] >= st && f[0] < st + l).unwrap();
            assert!(f[15] < start + len, "sequence stays in its episode");
            assert!(f.windows(2).all(|w| w[1] - w[0] == b.delta[i]), "spacing is Δ");
            assert!(b.delta[i] >= 8 && b.delta[i] <= 16.min((len - 1) / 15), "Δ {} for L {len}", b.delta[i]);
            assert!(len > 15 * b.delta[i]);
            assert_ne!(len, 100, "episodes with L ≤ 15·8 are never used");
            deltas.insert(b.delta[i]);
            // Raw actions are the milestone frames' actions.
            for k in 0..16 {
                assert_eq!(b.actions[(i * 16 + k) * 7], f[k] as f32);
            }
        }
        // State mode: min–max normalised to [−1, 1]; constant dims map to 0.
        assert!(b.obs.iter().all(|v| (-1.0..=1.0).contains(v)));
        assert_eq!(b.obs[1], 0.0);
    }
    assert!(deltas.len() > 4, "Δ varies: {deltas:?}");
}

#[test]
fn skills_are_looked_up_for_length_delta() {
    let d = Arc::new(data(&[300], 8));
    let mut table = SkillTable::zeros(300, 8, 16, 16);
    for f in 0..300 {
        for l in 8..=16 {
            let mut z = [0f32; 16];
            z[0] = f as f32;
            z[1] = l as f32;
            table.set(f, l, &z);
        }
    }
    let mut s = Sampler::new(d, cfg(true), 1).unwrap();
    let b = s.next_dtamp(&ActionSource::Skills(Arc::new(table)));
    assert_eq!(b.action_dim, 16);
    for i in 0..b.b {
        for k in 0..16 {
            let a = &b.actions[(i * 16 + k) * 16..(i * 16 + k + 1) * 16];
            assert_eq!(a[0], b.frames[i * 16 + k] as f32);
            assert_eq!(a[1], b.delta[i] as f32, "skill of length Δ");
        }
    }
    // rgb: B × H × 3 × S × S, pixel value f mod 256 normalised.
    assert_eq!(b.obs.len(), 6 * 16 * 3 * 64);
    let f0 = b.frames[0];
    assert!((b.obs[0] - ((f0 % 256) as f32 * 2.0 / 255.0 - 1.0)).abs() < 1e-6);
    assert_eq!(b.obs, b.target, "no augmentation configured");
}

#[test]
fn lmp_windows_are_padded_like_the_reference() {
    let d = Arc::new(data(&[60, 200], 4));
    let mut s = Sampler::new(d, cfg(false), 9).unwrap();
    for _ in 0..30 {
        let b = s.next_lmp();
        for i in 0..b.b {
            let l = b.len[i];
            assert!((8..=16).contains(&l));
            let a = &b.actions[i * 16 * 7..(i + 1) * 16 * 7];
            let first = a[0];
            for k in 0..16 {
                let row = &a[k * 7..k * 7 + 7];
                if k < l {
                    assert_eq!(row[0], first + k as f32, "consecutive frames");
                } else {
                    assert!(row[..6].iter().all(|&v| v == 0.0), "padded motion dims are 0");
                    assert_eq!(row[6], a[(l - 1) * 7 + 6], "padded gripper repeats the last");
                }
                // The skill decoder's proprioception is the normalised robot_obs of the slot's frame,
                // i.e. the leading ROBOT_OBS_DIM entries of the state observation.
                let slot = i * 16 + k;
                let obs = &b.obs[slot * STATE_DIM..slot * STATE_DIM + ROBOT_OBS_DIM];
                assert_eq!(&b.proprio[slot * ROBOT_OBS_DIM..(slot + 1) * ROBOT_OBS_DIM], obs);
            }
        }
    }
}

#[test]
fn batches_are_deterministic_and_augmentation_is_shared_per_time_slot() {
    let d = Arc::new(data(&[400], 16));
    let mut c = cfg(true);
    c.augment = AugmentConfig::reference(16);
    let mut a = Sampler::new(Arc::clone(&d), c, 5).unwrap();
    let mut b = Sampler::new(Arc::clone(&d), c, 5).unwrap();
    let x = a.next_dtamp(&ActionSource::Raw);
    assert_eq!(x, b.next_dtamp(&ActionSource::Raw));
    // Resuming at batch counter k gives batch k.
    let x2 = a.next_dtamp(&ActionSource::Raw);
    let mut r = Sampler::new(Arc::clone(&d), c, 5).unwrap();
    r.counter = 1;
    assert_eq!(r.next_dtamp(&ActionSource::Raw), x2);
    assert_ne!(x.obs, x.target, "augmentation changed the inputs");
    // Prefetching yields the same batches and reports its waiting time.
    let mut s = Sampler::new(Arc::clone(&d), c, 5).unwrap();
    let mut p = Prefetcher::new(2, move || s.next_dtamp(&ActionSource::Raw));
    assert_eq!(p.next_batch(), x);
    assert_eq!(p.next_batch(), x2);
    assert!((0.0..=1.0).contains(&p.wait_fraction()));
}

#[test]
fn one_draw_per_time_slot_unless_per_sample() {
    // All frames show the same gradient image, so any difference comes from augmentation.
    let size = 16;
    let mut d = data(&[400], size);
    let grad: Vec<u8> = (0..size * size * 3).map(|i| (i % 200) as u8 + 20).collect();
    for f in 0..400 {
        d.images[f * grad.len()..(f + 1) * grad.len()].copy_from_slice(&grad);
    }
    let d = Arc::new(d);
    let mut c = cfg(true);
    c.augment = AugmentConfig::reference(64);
    let dim = 3 * size * size;
    let slot = |b: &dtamp::data::sampler::DtampBatch, i: usize, k: usize| {
        b.obs[(i * 16 + k) * dim..(i * 16 + k + 1) * dim].to_vec()
    };
    let b = Sampler::new(Arc::clone(&d), c, 2).unwrap().next_dtamp(&ActionSource::Raw);
    assert_eq!(slot(&b, 0, 3), slot(&b, 1, 3), "shared across the batch at a time slot");
    assert_ne!(slot(&b, 0, 3), slot(&b, 0, 4), "different slots get different draws");
    c.per_sample = true;
    let b = Sampler::new(d, c, 2).unwrap().next_dtamp(&ActionSource::Raw);
    assert_ne!(slot(&b, 0, 3), slot(&b, 1, 3), "per-sample draws differ");
}
