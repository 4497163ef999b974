//! Image tiles: network images (CHW in [−1, 1]) to RGB bytes and grids of equally sized tiles. Used by the reconstruction grid, the milestone strips and the rollout GIFs.

use anyhow::Result;
use std::path::Path;

/// A CHW image in [−1, 1] (the networks' layout) as H × W × 3 bytes.
pub fn chw_to_rgb(chw: &[f32], size: usize) -> Vec<u8> {
    let n = size * size;
    let mut out = vec![0u8; 3 * n];
    for p in 0..n {
        for c in 0..3 {
            out[3 * p + c] = ((chw[c * n + p] + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// A grid of `cols` × `rows` square tiles of `size` px, each drawn `scale`× (nearest), separated
/// by `gap` white pixels; empty cells stay white.
pub struct Grid {
    pub image: image::RgbImage,
    size: usize,
    scale: usize,
    gap: usize,
}

impl Grid {
    pub fn new(cols: usize, rows: usize, size: usize, scale: usize, gap: usize) -> Grid {
        let cell = size * scale + gap;
        let image =
            image::RgbImage::from_pixel((cols * cell + gap) as u32, (rows * cell + gap) as u32, image::Rgb([255; 3]));
        Grid { image, size, scale, gap }
    }

    /// Draws an H × W × 3 tile at (col, row).
    pub fn put(&mut self, col: usize, row: usize, rgb: &[u8]) {
        let (s, k) = (self.size, self.scale);
        let cell = s * k + self.gap;
        let (x0, y0) = (self.gap + col * cell, self.gap + row * cell);
        for y in 0..s * k {
            for x in 0..s * k {
                let i = 3 * ((y / k) * s + x / k);
                self.image.put_pixel((x0 + x) as u32, (y0 + y) as u32, image::Rgb([rgb[i], rgb[i + 1], rgb[i + 2]]));
            }
        }
    }

    /// Outlines the tile at (col, row) in `color` (2 px, inside the gap).
    pub fn outline(&mut self, col: usize, row: usize, color: [u8; 3]) {
        let cell = self.size * self.scale + self.gap;
        let (x0, y0) = ((self.gap + col * cell) as i64, (self.gap + row * cell) as i64);
        let side = (self.size * self.scale) as i64;
        let (w, h) = (self.image.width() as i64, self.image.height() as i64);
        for t in 1..=2i64 {
            for i in -t..side + t {
                for (x, y) in
                    [(x0 + i, y0 - t), (x0 + i, y0 + side - 1 + t), (x0 - t, y0 + i), (x0 + side - 1 + t, y0 + i)]
                {
                    if (0..w).contains(&x) && (0..h).contains(&y) {
                        self.image.put_pixel(x as u32, y as u32, image::Rgb(color));
                    }
                }
            }
        }
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        crate::util::save_png(&self.image, path)
    }
}
