//! Visualisation: headless charts (egui_plot) and image strips.

pub mod images;
pub mod plot;
