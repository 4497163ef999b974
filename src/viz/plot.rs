//! Line and bar charts drawn with egui_plot, headless: egui lays the plot out and tessellates it into
//! triangle meshes, which a small CPU rasteriser here paints into an RGBA image (no GPU, no window,
//! no system libraries). Used for loss curves and evaluation charts.

use anyhow::Result;
use egui::epaint::{ClippedPrimitive, Color32, ImageData, Primitive, TextureId};
use egui_plot::{Bar, BarChart, GridInput, GridMark, Legend, Line, Plot, PlotPoints, uniform_grid_spacer};
use std::collections::HashMap;
use std::path::Path;

/// One named curve.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<[f64; 2]>,
}

/// One bar: (name, value, error half-width).
pub type BarValue = (String, f64, f64);
/// A group of bars at one x position: (group label, bars).
pub type BarGroup = (String, Vec<BarValue>);

/// What to draw.
pub enum Chart<'a> {
    Lines(&'a [Series]),
    Bars(&'a [BarGroup]),
}

/// Renders a chart to a PNG file (written atomically).
pub fn save_chart(path: &Path, title: &str, x_label: &str, y_label: &str, chart: Chart, size: [u32; 2]) -> Result<()> {
    crate::util::save_png(&render_chart(title, x_label, y_label, chart, size), path)
}

const PALETTE: [Color32; 10] = [
    Color32::from_rgb(31, 119, 180),
    Color32::from_rgb(214, 39, 40),
    Color32::from_rgb(44, 160, 44),
    Color32::from_rgb(255, 127, 14),
    Color32::from_rgb(148, 103, 189),
    Color32::from_rgb(23, 190, 207),
    Color32::from_rgb(140, 86, 75),
    Color32::from_rgb(227, 119, 194),
    Color32::from_rgb(127, 127, 127),
    Color32::from_rgb(188, 189, 34),
];

/// Renders a chart into an RGBA image.
pub fn render_chart(title: &str, x_label: &str, y_label: &str, chart: Chart, size: [u32; 2]) -> image::RgbaImage {
    let ctx = egui::Context::default();
    ctx.set_visuals(egui::Visuals::light());
    let rect = egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(size[0] as f32, size[1] as f32));
    let mut textures: HashMap<TextureId, (usize, usize, Vec<Color32>)> = HashMap::new();
    let mut prims = Vec::new();
    // Two passes: the first lays out (text sizes, legend), the second draws with that layout.
    for _ in 0..2 {
        let input = egui::RawInput { screen_rect: Some(rect), ..Default::default() };
        let out = ctx.run_ui(input, |ui| {
            egui::CentralPanel::default().show(ui, |ui| {
                ui.heading(title);
                let plot = Plot::new("chart")
                    .legend(Legend::default())
                    .x_axis_label(x_label)
                    .y_axis_label(y_label)
                    .y_grid_spacer(uniform_grid_spacer(|g: GridInput| {
                        let span = (g.bounds.1 - g.bounds.0).abs().max(1e-12);
                        let step = 10f64.powf((span / 6.0).log10().floor());
                        [step, step * 5.0, step * 10.0]
                    }))
                    .y_axis_formatter(|mark, range| {
                        let span = (range.end() - range.start()).abs().max(1e-12);
                        let decimals = (-(span / 6.0).log10().floor()).clamp(0.0, 8.0) as usize;
                        format!("{:.*}", decimals, mark.value)
                    })
                    .allow_drag(false)
                    .allow_zoom(false)
                    .allow_scroll(false);
                // Bar groups sit at x = 0, 1, 2, …: one tick per group, named by its label.
                let plot = match &chart {
                    Chart::Bars(groups) => {
                        let labels: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
                        let n = labels.len();
                        plot.x_grid_spacer(move |_: GridInput| {
                            (0..n).map(|i| GridMark { value: i as f64, step_size: 1.0 }).collect()
                        })
                        .x_axis_formatter(move |mark, _| group_label(&labels, mark.value))
                    }
                    Chart::Lines(_) => plot,
                };
                plot.show(ui, |p| match &chart {
                    Chart::Lines(series) => {
                        for (k, s) in series.iter().enumerate() {
                            let pts: PlotPoints = s.points.iter().copied().collect();
                            p.line(Line::new(s.name.clone(), pts).color(PALETTE[k % PALETTE.len()]).width(2.0));
                        }
                    }
                    Chart::Bars(groups) => {
                        let n_bars = groups.iter().map(|g| g.1.len()).max().unwrap_or(1).max(1);
                        let width = 0.8 / n_bars as f64;
                        let names: Vec<String> =
                            groups.first().map(|g| g.1.iter().map(|b| b.0.clone()).collect()).unwrap_or_default();
                        for (k, name) in names.iter().enumerate() {
                            let bars: Vec<Bar> = groups
                                .iter()
                                .enumerate()
                                .filter_map(|(gi, g)| g.1.get(k).map(|b| (gi, b)))
                                .map(|(gi, b)| {
                                    Bar::new(gi as f64 + (k as f64 - (n_bars as f64 - 1.0) / 2.0) * width, b.1)
                                        .width(width * 0.9)
                                })
                                .collect();
                            p.bar_chart(BarChart::new(name.clone(), bars).color(PALETTE[k % PALETTE.len()]));
                            // Error bars as vertical lines.
                            for (gi, g) in groups.iter().enumerate() {
                                if let Some(b) = g.1.get(k)
                                    && b.2 > 0.0
                                {
                                    let x = gi as f64 + (k as f64 - (n_bars as f64 - 1.0) / 2.0) * width;
                                    let pts: PlotPoints = vec![[x, b.1 - b.2], [x, b.1 + b.2]].into_iter().collect();
                                    p.line(Line::new("", pts).color(Color32::BLACK).width(1.5));
                                }
                            }
                        }
                    }
                });
            });
        });
        for (id, deltas) in &out.textures_delta.set {
            for delta in deltas.iter() {
                let ImageData::Color(img) = &delta.image;
                let (w, h) = (img.size[0], img.size[1]);
                match delta.pos {
                    None => {
                        textures.insert(*id, (w, h, img.pixels.clone()));
                    }
                    Some([x0, y0]) => {
                        if let Some((tw, _, px)) = textures.get_mut(id) {
                            for y in 0..h {
                                for x in 0..w {
                                    px[(y0 + y) * *tw + x0 + x] = img.pixels[y * w + x];
                                }
                            }
                        }
                    }
                }
            }
        }
        prims = ctx.tessellate(out.shapes, out.pixels_per_point);
    }
    rasterize(&prims, &textures, size)
}

/// The label of the bar group at x (groups sit at integer x); empty between groups.
fn group_label(labels: &[String], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() > 1e-6 || i < 0.0 {
        return String::new();
    }
    labels.get(i as usize).cloned().unwrap_or_default()
}

/// Paints premultiplied-alpha triangle meshes (egui's output) over a white canvas.
fn rasterize(
    prims: &[ClippedPrimitive],
    tex: &HashMap<TextureId, (usize, usize, Vec<Color32>)>,
    size: [u32; 2],
) -> image::RgbaImage {
    let (w, h) = (size[0] as usize, size[1] as usize);
    let mut fb = vec![[1.0f32; 4]; w * h];
    for p in prims {
        let Primitive::Mesh(mesh) = &p.primitive else { continue };
        let Some((tw, th, texels)) = tex.get(&mesh.texture_id) else { continue };
        let clip = p.clip_rect;
        for tri in mesh.indices.chunks_exact(3) {
            let v = [&mesh.vertices[tri[0] as usize], &mesh.vertices[tri[1] as usize], &mesh.vertices[tri[2] as usize]];
            let (x0, x1) = (
                v.iter().map(|v| v.pos.x).fold(f32::MAX, f32::min),
                v.iter().map(|v| v.pos.x).fold(f32::MIN, f32::max),
            );
            let (y0, y1) = (
                v.iter().map(|v| v.pos.y).fold(f32::MAX, f32::min),
                v.iter().map(|v| v.pos.y).fold(f32::MIN, f32::max),
            );
            let xs = (x0.max(clip.min.x).floor().max(0.0) as usize, (x1.min(clip.max.x).ceil() as usize).min(w));
            let ys = (y0.max(clip.min.y).floor().max(0.0) as usize, (y1.min(clip.max.y).ceil() as usize).min(h));
            let area = (v[1].pos.x - v[0].pos.x) * (v[2].pos.y - v[0].pos.y)
                - (v[2].pos.x - v[0].pos.x) * (v[1].pos.y - v[0].pos.y);
            if area.abs() < 1e-12 {
                continue;
            }
            for py in ys.0..ys.1 {
                for px in xs.0..xs.1 {
                    let (cx, cy) = (px as f32 + 0.5, py as f32 + 0.5);
                    let e = |a: &egui::epaint::Vertex, b: &egui::epaint::Vertex| {
                        (b.pos.x - a.pos.x) * (cy - a.pos.y) - (cx - a.pos.x) * (b.pos.y - a.pos.y)
                    };
                    let (w0, w1, w2) = (e(v[1], v[2]) / area, e(v[2], v[0]) / area, e(v[0], v[1]) / area);
                    if w0 < -1e-6 || w1 < -1e-6 || w2 < -1e-6 {
                        continue;
                    }
                    let u = w0 * v[0].uv.x + w1 * v[1].uv.x + w2 * v[2].uv.x;
                    let t = w0 * v[0].uv.y + w1 * v[1].uv.y + w2 * v[2].uv.y;
                    let tx = ((u * *tw as f32) as usize).min(tw - 1);
                    let ty = ((t * *th as f32) as usize).min(th - 1);
                    let texel = texels[ty * tw + tx].to_array();
                    let mut c = [0f32; 4];
                    for k in 0..4 {
                        let vc = w0 * v[0].color.to_array()[k] as f32
                            + w1 * v[1].color.to_array()[k] as f32
                            + w2 * v[2].color.to_array()[k] as f32;
                        c[k] = vc / 255.0 * texel[k] as f32 / 255.0;
                    }
                    let dst = &mut fb[py * w + px];
                    for k in 0..3 {
                        dst[k] = c[k] + dst[k] * (1.0 - c[3]);
                    }
                }
            }
        }
    }
    image::RgbaImage::from_fn(size[0], size[1], |x, y| {
        let p = fb[y as usize * w + x as usize];
        image::Rgba([(p[0] * 255.0) as u8, (p[1] * 255.0) as u8, (p[2] * 255.0) as u8, 255])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bar_groups_are_named_at_their_positions() {
        let labels = vec!["1 task".to_string(), "2 tasks".to_string()];
        assert_eq!(group_label(&labels, 0.0), "1 task");
        assert_eq!(group_label(&labels, 1.0), "2 tasks");
        assert_eq!(group_label(&labels, 0.5), "");
        assert_eq!(group_label(&labels, 2.0), "");
        assert_eq!(group_label(&labels, -1.0), "");
    }

    #[test]
    fn a_line_chart_has_ink_and_colour() {
        let s =
            vec![Series { name: "loss".into(), points: (0..50).map(|i| [i as f64, 1.0 / (1.0 + i as f64)]).collect() }];
        let img = render_chart("test", "step", "loss", Chart::Lines(&s), [400, 300]);
        let px: Vec<[u8; 4]> = img.pixels().map(|p| p.0).collect();
        let dark = px.iter().filter(|p| p[0] < 100 && p[1] < 100 && p[2] < 100).count();
        let blue = px.iter().filter(|p| p[2] > 150 && p[0] < 100).count();
        assert!(dark > 200, "text and axes are drawn ({dark} dark pixels)");
        assert!(blue > 50, "the curve is drawn in blue ({blue} pixels)");
        if let Ok(dir) = std::env::var("DTAMP_PLOT_SAMPLE") {
            img.save(std::path::Path::new(&dir).join("sample_chart.png")).unwrap();
        }
    }
}
