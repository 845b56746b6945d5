//! What the demo draws over its renders: each drag as an arrow from its start to its end pixel,
//! and a panel of the displacement's magnitude on the visible surface (a colour map with a
//! scale bar, in mm). Drawn with plotters on 8-bit RGB.

use std::path::Path;

use glam::Vec2;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::FontStyle;

use super::png::RgbaImage;
use crate::error::{Error, Result};

/// The arrows' colour: yellow, which the skin and bone presets do not use.
pub const ARROW: [u8; 3] = [255, 214, 0];

/// Where plotters finds its font: DejaVu Sans (Debian's `fonts-dejavu-core`).
const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers DejaVu Sans as plotters' "sans-serif" (once per process).
pub fn register_font() -> Result<()> {
    static REGISTERED: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let path = FONT_PATHS.iter().find(|p| Path::new(p).is_file()).ok_or_else(|| {
                format!(
                    "text in images needs the DejaVu Sans font (one of {}): apt-get install fonts-dejavu-core",
                    FONT_PATHS.join(", ")
                )
            })?;
            let bytes = std::fs::read(path).map_err(|e| format!("{path}: {e}"))?;
            plotters::style::register_font("sans-serif", FontStyle::Normal, Box::leak(bytes.into_boxed_slice()))
                .map_err(|_| format!("{path}: not a usable TrueType font"))
        })
        .clone()
        .map_err(Error::Check)
}

fn draw_err<E: std::fmt::Debug>(e: E) -> Error {
    Error::Check(format!("drawing the demo's annotations: {e:?}"))
}

/// `img` with an arrow per (from, to) pixel pair: a line, a head of two strokes at the end and
/// a dot at the start, outlined in black so that it reads on skin and on air alike.
pub fn with_arrows(img: &RgbaImage, arrows: &[(Vec2, Vec2)]) -> Result<RgbaImage> {
    let (w, h) = (img.width, img.height);
    let mut buf = img.to_rgb8();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let thick = (w.max(h) / 256).max(1);
        let yellow = RGBColor(ARROW[0], ARROW[1], ARROW[2]);
        for &(from, to) in arrows {
            let d = to - from;
            let len = d.length();
            let head = (0.3 * len).clamp(4.0, 14.0 * thick as f32);
            let dir = if len > 0.0 { d / len } else { Vec2::X };
            let side = Vec2::new(-dir.y, dir.x);
            let p = |v: Vec2| (v.x.round() as i32, v.y.round() as i32);
            let strokes =
                [(from, to), (to, to - dir * head + side * head * 0.6), (to, to - dir * head - side * head * 0.6)];
            for (color, width) in [(BLACK, thick + 2), (yellow, thick)] {
                for &(a, b) in &strokes {
                    root.draw(&PathElement::new(vec![p(a), p(b)], color.stroke_width(width))).map_err(draw_err)?;
                }
                root.draw(&Circle::new(p(from), (width + 1) as i32, color.filled())).map_err(draw_err)?;
            }
        }
        root.present().map_err(draw_err)?;
    }
    Ok(RgbaImage::from_rgb8(w, h, &buf))
}

/// The displacement panel: per pixel the magnitude (mm) where a ray hits visible tissue, `None`
/// where it misses (black); viridis from 0 to `max_mm`, with a scale bar and its labels (the
/// labels only where the font is installed: without it the panel has its bar and no text).
pub fn displacement_panel(width: u32, height: u32, mm: &[Option<f32>], max_mm: f32) -> Result<RgbaImage> {
    if mm.len() != (width * height) as usize {
        return Err(Error::Check(format!("{} displacements for a {width}x{height} panel", mm.len())));
    }
    let labels = register_font().is_ok();
    let scale = max_mm.max(1e-6);
    let mut buf = vec![0u8; mm.len() * 3];
    for (i, m) in mm.iter().enumerate() {
        if let Some(v) = m {
            let c = ViridisRGB.get_color((v / scale).clamp(0.0, 1.0) as f64);
            buf[3 * i..3 * i + 3].copy_from_slice(&[c.0, c.1, c.2]);
        }
    }
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        let font = (height / 28).max(9);
        let (bx, bw) = (width as i32 - width as i32 / 12, (width / 40).max(4) as i32);
        let (top, bottom) = (height as i32 / 8, height as i32 * 7 / 8);
        for y in top..bottom {
            let t = (bottom - y) as f64 / (bottom - top) as f64;
            let c = ViridisRGB.get_color(t);
            root.draw(&PathElement::new(vec![(bx, y), (bx + bw, y)], c.stroke_width(1))).map_err(draw_err)?;
        }
        if labels {
            let style = ("sans-serif", font).into_font().color(&WHITE).pos(Pos::new(HPos::Right, VPos::Center));
            root.draw(&Text::new(format!("{max_mm:.1} mm"), (bx - 4, top), style.clone())).map_err(draw_err)?;
            root.draw(&Text::new("0 mm".to_string(), (bx - 4, bottom), style)).map_err(draw_err)?;
            let caption = ("sans-serif", font).into_font().color(&WHITE);
            root.draw(&Text::new("|displacement| on the visible surface".to_string(), (6, 6), caption))
                .map_err(draw_err)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(RgbaImage::from_rgb8(width, height, &buf))
}
