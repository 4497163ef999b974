//! What library code writes and reports through: atomic file writes, folder locks, PNG files and
//! progress bars.

pub mod lock;

use anyhow::{Context, Result};
use std::path::Path;

/// Writes a file through a temporary sibling and a rename.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// Writes an image as a PNG, atomically (temporary sibling + rename).
pub fn save_png<P, C>(img: &image::ImageBuffer<P, C>, path: &Path) -> Result<()>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let tmp = path.with_extension("png.tmp");
    img.save_with_format(&tmp, image::ImageFormat::Png).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// Writes `rgb` (size × size × 3 bytes) as a PNG, atomically.
pub fn write_rgb_png(path: &Path, size: u32, rgb: &[u8]) -> Result<()> {
    let img = image::RgbImage::from_raw(size, size, rgb.to_vec()).context("image buffer has the wrong size")?;
    save_png(&img, path)
}

/// A progress bar with ETA (hidden when `show` is false, e.g. in tests).
pub fn progress_bar(len: u64, show: bool, label: &str) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{label:>8} [{{elapsed_precise}}] {{bar:40}} {{pos}}/{{len}} ({{per_sec}}, ETA {{eta}}) {{msg}}"
        ))
        .expect("template"),
    );
    bar
}
