//! Image augmentation as in the reference (`datasets/augmentation.py`, dtamp-reference §4.5): a
//! random integer shift with zero fill (±6 px at 128 px, scaled for other sizes), then colour jitter
//! (brightness and contrast factors in [0.9, 1.1], hue shift in [−0.02, 0.02] of a turn, applied in a
//! random order, like torchvision's `ColorJitter`), on uint8, then normalisation x ↦ 2x/255 − 1.
//!
//! The reference draws **one** shift and one jitter per time slot and shares it across the batch;
//! `Draw` can instead be made per sample (`per_sample = true`).

use rand::Rng;
use rand::seq::SliceRandom;

/// Augmentation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AugmentConfig {
    /// Maximal shift in pixels at this image size.
    pub max_shift: i32,
    pub brightness: f32,
    pub contrast: f32,
    pub hue: f32,
}

impl AugmentConfig {
    /// The reference's settings, with the shift scaled from 6 px at 128 px to `size`.
    pub fn reference(size: u32) -> AugmentConfig {
        AugmentConfig {
            max_shift: ((6.0 * size as f64 / 128.0).round() as i32).max(1),
            brightness: 0.1,
            contrast: 0.1,
            hue: 0.02,
        }
    }

    pub const NONE: AugmentConfig = AugmentConfig { max_shift: 0, brightness: 0.0, contrast: 0.0, hue: 0.0 };
}

/// One random draw of the augmentation parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Draw {
    pub dx: i32,
    pub dy: i32,
    pub brightness: f32,
    pub contrast: f32,
    pub hue: f32,
    /// Order of the three colour operations (indices 0 brightness, 1 contrast, 2 hue).
    pub order: [u8; 3],
}

impl Draw {
    pub const IDENTITY: Draw = Draw { dx: 0, dy: 0, brightness: 1.0, contrast: 1.0, hue: 0.0, order: [0, 1, 2] };

    pub fn sample<R: Rng>(cfg: &AugmentConfig, rng: &mut R) -> Draw {
        let mut order = [0u8, 1, 2];
        order.shuffle(rng);
        let f = |r: &mut R, a: f32| if a > 0.0 { r.random_range(1.0 - a..1.0 + a) } else { 1.0 };
        Draw {
            dx: if cfg.max_shift > 0 { rng.random_range(-cfg.max_shift..=cfg.max_shift) } else { 0 },
            dy: if cfg.max_shift > 0 { rng.random_range(-cfg.max_shift..=cfg.max_shift) } else { 0 },
            brightness: f(rng, cfg.brightness),
            contrast: f(rng, cfg.contrast),
            hue: if cfg.hue > 0.0 { rng.random_range(-cfg.hue..cfg.hue) } else { 0.0 },
            order,
        }
    }
}

/// x ↦ 2x/255 − 1 for every uint8 value.
fn normalize_lut() -> &'static [f32; 256] {
    static LUT: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    LUT.get_or_init(|| std::array::from_fn(|v| v as f32 * (2.0 / 255.0) - 1.0))
}

/// Normalises an H × W × 3 uint8 image into a 3 × H × W float image in [−1, 1] (no augmentation).
pub fn normalize_chw(src: &[u8], size: usize, out: &mut [f32]) {
    let lut = normalize_lut();
    let plane = size * size;
    let (r, rest) = out[..3 * plane].split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for (p, px) in src[..3 * plane].chunks_exact(3).enumerate() {
        r[p] = lut[px[0] as usize];
        g[p] = lut[px[1] as usize];
        b[p] = lut[px[2] as usize];
    }
}

/// `v ↦ round(a·v + c)` clamped to uint8, as a table (brightness: c = 0; contrast: blend with the mean).
fn affine_lut(a: f32, c: f32) -> [u8; 256] {
    std::array::from_fn(|v| (a * v as f32 + c).round().clamp(0.0, 255.0) as u8)
}

/// Augments an H × W × 3 uint8 image with `d` and writes the normalised 3 × H × W result to `out`.
/// `scratch` must hold H × W × 3 bytes. Brightness and contrast are per-value maps, so they run
/// as 256-entry tables; the result equals the per-pixel formulas exactly (a unit test checks it).
pub fn augment_chw(src: &[u8], size: usize, d: &Draw, scratch: &mut [u8], out: &mut [f32]) {
    // Shift with zero fill (zero is −1 after normalisation, like the reference's fill): output
    // pixel (x, y) is source pixel (x − dx, y − dy), copied a row segment at a time.
    let n = size as i32;
    let row = 3 * size;
    let (x0, x1) = (d.dx.clamp(0, n), (n + d.dx).clamp(0, n));
    for y in 0..n {
        let dst = &mut scratch[y as usize * row..(y as usize + 1) * row];
        let sy = y - d.dy;
        if sy < 0 || sy >= n || x0 >= x1 {
            dst.fill(0);
            continue;
        }
        let (a, b) = (3 * x0 as usize, 3 * x1 as usize);
        dst[..a].fill(0);
        dst[b..].fill(0);
        let s0 = sy as usize * row + 3 * (x0 - d.dx) as usize;
        dst[a..b].copy_from_slice(&src[s0..s0 + (b - a)]);
    }
    let px = size * size;
    for &op in &d.order {
        match op {
            0 if d.brightness != 1.0 => {
                let lut = affine_lut(d.brightness, 0.0);
                scratch[..3 * px].iter_mut().for_each(|v| *v = lut[*v as usize]);
            }
            1 if d.contrast != 1.0 => {
                // torchvision: blend with the mean of the grayscale image.
                let mean = scratch[..3 * px]
                    .chunks_exact(3)
                    .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
                    .sum::<f32>()
                    / px as f32;
                let lut = affine_lut(d.contrast, (1.0 - d.contrast) * mean);
                scratch[..3 * px].iter_mut().for_each(|v| *v = lut[*v as usize]);
            }
            2 if d.hue != 0.0 => shift_hue(&mut scratch[..3 * px], d.hue),
            _ => {}
        }
    }
    normalize_chw(scratch, size, out);
}

/// Rotates the hue of every RGB pixel by `hue` turns (torchvision's `adjust_hue`, through HSV).
fn shift_hue(pixels: &mut [u8], hue: f32) {
    for p in pixels.chunks_exact_mut(3) {
        let (h, s, v) = rgb_to_hsv(p[0], p[1], p[2]);
        let (r, g, b) = hsv_to_rgb((h + hue).rem_euclid(1.0), s, v);
        p[0] = r;
        p[1] = g;
        p[2] = b;
    }
}

fn rgb_to_hsv(r: u8, g: u8, b: u8) -> (f32, f32, f32) {
    let (r, g, b) = (r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let h = if d == 0.0 {
        0.0
    } else if max == r {
        ((g - b) / d).rem_euclid(6.0) / 6.0
    } else if max == g {
        ((b - r) / d + 2.0) / 6.0
    } else {
        ((r - g) / d + 4.0) / 6.0
    };
    let s = if max == 0.0 { 0.0 } else { d / max };
    (h, s, max)
}

fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (u8, u8, u8) {
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - f * s), v * (1.0 - (1.0 - f) * s));
    let (r, g, b) = match (i as i32).rem_euclid(6) {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    let c = |x: f32| (x * 255.0).round().clamp(0.0, 255.0) as u8;
    (c(r), c(g), c(b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn img(size: usize) -> Vec<u8> {
        (0..size * size * 3).map(|i| ((i * 37) % 251) as u8).collect()
    }

    #[test]
    fn identity_draw_is_plain_normalisation() {
        let src = img(8);
        let mut a = vec![0f32; 3 * 64];
        let mut b = vec![0f32; 3 * 64];
        let mut scratch = vec![0u8; 8 * 8 * 3];
        augment_chw(&src, 8, &Draw::IDENTITY, &mut scratch, &mut a);
        normalize_chw(&src, 8, &mut b);
        assert_eq!(a, b);
        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
        // CHW: channel 0 of pixel (0, 1) is src[3].
        assert!((b[1] - (src[3] as f32 * 2.0 / 255.0 - 1.0)).abs() < 1e-6);
    }

    #[test]
    fn shift_moves_pixels_and_fills_with_minus_one() {
        let src = img(6);
        let mut out = vec![0f32; 3 * 36];
        let mut scratch = vec![0u8; 6 * 6 * 3];
        let d = Draw { dx: 2, dy: 1, ..Draw::IDENTITY };
        augment_chw(&src, 6, &d, &mut scratch, &mut out);
        // Output pixel (y=1, x=2) is source pixel (0, 0).
        assert!((out[6 + 2] - (src[0] as f32 * 2.0 / 255.0 - 1.0)).abs() < 1e-6);
        assert_eq!(out[0], -1.0, "filled border");
    }

    #[test]
    fn hsv_round_trip_and_draw_ranges() {
        for (r, g, b) in [(10u8, 200u8, 30u8), (255, 255, 0), (0, 0, 0), (128, 64, 200)] {
            let (h, s, v) = rgb_to_hsv(r, g, b);
            let back = hsv_to_rgb(h, s, v);
            assert!((back.0 as i32 - r as i32).abs() <= 1 && (back.1 as i32 - g as i32).abs() <= 1);
        }
        let cfg = AugmentConfig::reference(64);
        assert_eq!(cfg.max_shift, 3);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        for _ in 0..100 {
            let d = Draw::sample(&cfg, &mut rng);
            assert!(d.dx.abs() <= 3 && d.dy.abs() <= 3);
            assert!((0.9..=1.1).contains(&d.brightness) && (0.9..=1.1).contains(&d.contrast));
            assert!(d.hue.abs() <= 0.02);
        }
    }

    /// The per-pixel normalisation the table version replaced (an oracle of the test below).
    fn normalize_chw_per_pixel(src: &[u8], size: usize, out: &mut [f32]) {
        let plane = size * size;
        for p in 0..plane {
            for c in 0..3 {
                out[c * plane + p] = src[p * 3 + c] as f32 * (2.0 / 255.0) - 1.0;
            }
        }
    }

    /// The per-pixel augmentation the table version replaced (an oracle of the test below).
    fn augment_chw_per_pixel(src: &[u8], size: usize, d: &Draw, scratch: &mut [u8], out: &mut [f32]) {
        // Shift with zero fill (zero is −1 after normalisation, like the reference's fill).
        let n = size as i32;
        for y in 0..n {
            for x in 0..n {
                let (sx, sy) = (x - d.dx, y - d.dy);
                let o = ((y * n + x) * 3) as usize;
                if sx >= 0 && sy >= 0 && sx < n && sy < n {
                    let i = ((sy * n + sx) * 3) as usize;
                    scratch[o..o + 3].copy_from_slice(&src[i..i + 3]);
                } else {
                    scratch[o..o + 3].fill(0);
                }
            }
        }
        for &op in &d.order {
            match op {
                0 if d.brightness != 1.0 => {
                    for v in scratch.iter_mut() {
                        *v = (*v as f32 * d.brightness).round().clamp(0.0, 255.0) as u8;
                    }
                }
                1 if d.contrast != 1.0 => {
                    // torchvision: blend with the mean of the grayscale image.
                    let mean = scratch
                        .chunks(3)
                        .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
                        .sum::<f32>()
                        / (size * size) as f32;
                    for v in scratch.iter_mut() {
                        *v = (d.contrast * *v as f32 + (1.0 - d.contrast) * mean).round().clamp(0.0, 255.0) as u8;
                    }
                }
                2 if d.hue != 0.0 => shift_hue(scratch, d.hue),
                _ => {}
            }
        }
        normalize_chw_per_pixel(scratch, size, out);
    }

    #[test]
    fn tables_and_row_copies_equal_the_per_pixel_formulas() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let size = 16;
        let src: Vec<u8> = (0..size * size * 3).map(|_| rng.random::<u8>()).collect();
        let mut cfg = AugmentConfig::reference(128);
        cfg.max_shift = 20; // beyond the image too
        let (mut s1, mut s2) = (vec![0u8; size * size * 3], vec![0u8; size * size * 3]);
        let (mut a, mut b) = (vec![0f32; 3 * size * size], vec![0f32; 3 * size * size]);
        for _ in 0..300 {
            let d = Draw::sample(&cfg, &mut rng);
            augment_chw(&src, size, &d, &mut s1, &mut a);
            augment_chw_per_pixel(&src, size, &d, &mut s2, &mut b);
            assert_eq!(a, b, "{d:?}");
        }
        normalize_chw(&src, size, &mut a);
        normalize_chw_per_pixel(&src, size, &mut b);
        assert_eq!(a, b);
    }
}
