//! Area-averaging image downscaler with precomputed weights (no allocation per frame). CALVIN
//! renders 200×200 and resizes to the training resolution; we do the same from the render size to
//! the stored size.

/// Resamples square RGB images from `src` to `dst` pixels per side.
#[derive(Debug, Clone)]
pub struct Resizer {
    src: usize,
    dst: usize,
    /// For each destination index: (first source index, weights over consecutive source pixels).
    taps: Vec<(usize, Vec<f32>)>,
}

impl Resizer {
    pub fn new(src: u32, dst: u32) -> Resizer {
        let (s, d) = (src as usize, dst as usize);
        let scale = s as f64 / d as f64;
        let taps = (0..d)
            .map(|i| {
                if scale <= 1.0 {
                    // Upscaling or equal: nearest source pixel.
                    let j = (((i as f64 + 0.5) * scale) as usize).min(s - 1);
                    return (j, vec![1.0]);
                }
                let (a, b) = (i as f64 * scale, (i + 1) as f64 * scale);
                let first = a.floor() as usize;
                let last = (b.ceil() as usize).min(s);
                let w: Vec<f32> =
                    (first..last).map(|j| ((b.min(j as f64 + 1.0) - a.max(j as f64)) / scale) as f32).collect();
                (first, w)
            })
            .collect();
        Resizer { src: s, dst: d, taps }
    }

    pub fn is_identity(&self) -> bool {
        self.src == self.dst
    }

    /// Writes the resampled image of `input` (src × src × 3) into `out` (dst × dst × 3).
    pub fn resize(&self, input: &[u8], out: &mut [u8]) {
        debug_assert_eq!(input.len(), self.src * self.src * 3);
        debug_assert_eq!(out.len(), self.dst * self.dst * 3);
        if self.is_identity() {
            out.copy_from_slice(input);
            return;
        }
        for (oy, (y0, wy)) in self.taps.iter().enumerate() {
            for (ox, (x0, wx)) in self.taps.iter().enumerate() {
                let mut acc = [0f32; 3];
                for (dy, &a) in wy.iter().enumerate() {
                    let row = (y0 + dy) * self.src;
                    for (dx, &b) in wx.iter().enumerate() {
                        let p = (row + x0 + dx) * 3;
                        let w = a * b;
                        acc[0] += w * input[p] as f32;
                        acc[1] += w * input[p + 1] as f32;
                        acc[2] += w * input[p + 2] as f32;
                    }
                }
                let o = (oy * self.dst + ox) * 3;
                for c in 0..3 {
                    out[o + c] = acc[c].round().clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_stays_constant_and_halving_averages() {
        let img = vec![77u8; 10 * 10 * 3];
        let mut out = vec![0u8; 4 * 4 * 3];
        Resizer::new(10, 4).resize(&img, &mut out);
        assert!(out.iter().all(|&v| v == 77));
        // 2×2 checkerboard of 0/200 halves to 100.
        let mut img = vec![0u8; 4 * 4 * 3];
        for y in 0..4 {
            for x in 0..4 {
                if (x + y) % 2 == 0 {
                    img[(y * 4 + x) * 3..(y * 4 + x) * 3 + 3].fill(200);
                }
            }
        }
        let mut out = vec![0u8; 2 * 2 * 3];
        Resizer::new(4, 2).resize(&img, &mut out);
        assert!(out.iter().all(|&v| v == 100), "{out:?}");
    }
}
