//! PNG output (the `png` crate), written atomically.

use std::path::Path;

use crate::error::{Error, Result};

/// An RGBA image with premultiplied colour, composited over black when written.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbaImage {
    pub width: u32,
    pub height: u32,
    /// Rows top to bottom, 4 floats per pixel.
    pub pixels: Vec<[f32; 4]>,
}

impl RgbaImage {
    /// 8-bit RGB over black.
    pub fn to_rgb8(&self) -> Vec<u8> {
        let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
        self.pixels.iter().flat_map(|p| [q(p[0]), q(p[1]), q(p[2])]).collect()
    }

    /// From 8-bit RGB rows (opaque).
    pub fn from_rgb8(width: u32, height: u32, rgb: &[u8]) -> Self {
        let pixels =
            rgb.chunks_exact(3).map(|c| [c[0] as f32 / 255.0, c[1] as f32 / 255.0, c[2] as f32 / 255.0, 1.0]).collect();
        Self { width, height, pixels }
    }

    /// Largest difference of any channel of any pixel (same size).
    pub fn max_channel_diff(&self, other: &RgbaImage) -> f32 {
        assert_eq!((self.width, self.height), (other.width, other.height));
        self.pixels
            .iter()
            .zip(&other.pixels)
            .flat_map(|(x, y)| (0..4).map(move |c| (x[c] - y[c]).abs()))
            .fold(0.0f32, f32::max)
    }

    /// Side by side, `self` left, `other` right (same height).
    pub fn beside(&self, other: &RgbaImage) -> RgbaImage {
        assert_eq!(self.height, other.height);
        let width = self.width + other.width;
        let mut pixels = Vec::with_capacity((width * self.height) as usize);
        for y in 0..self.height as usize {
            pixels.extend_from_slice(&self.pixels[y * self.width as usize..(y + 1) * self.width as usize]);
            pixels.extend_from_slice(&other.pixels[y * other.width as usize..(y + 1) * other.width as usize]);
        }
        RgbaImage { width, height: self.height, pixels }
    }

    /// Peak signal-to-noise ratio of the 8-bit RGB images, in dB (infinite when identical).
    pub fn psnr(&self, other: &RgbaImage) -> f64 {
        let (a, b) = (self.to_rgb8(), other.to_rgb8());
        let mse = a.iter().zip(&b).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum::<f64>() / a.len() as f64;
        if mse == 0.0 {
            f64::INFINITY
        } else {
            10.0 * (255.0f64 * 255.0 / mse).log10()
        }
    }

    /// Fraction of pixels whose 8-bit RGB is not black.
    pub fn coverage(&self) -> f64 {
        self.to_rgb8().chunks(3).filter(|p| p.iter().any(|&c| c > 0)).count() as f64 / (self.width * self.height) as f64
    }

    pub fn write_png(&self, path: &Path) -> Result<()> {
        let bytes = self.png_bytes()?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("image.png");
        crate::files::write_atomic(dir, name, &bytes)?;
        Ok(())
    }

    /// The image as PNG bytes (8-bit RGB over black).
    pub fn png_bytes(&self) -> Result<Vec<u8>> {
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, self.width, self.height);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            enc.set_compression(png::Compression::Best);
            let mut w = enc.write_header().map_err(|e| Error::Check(format!("png: {e}")))?;
            w.write_image_data(&self.to_rgb8()).map_err(|e| Error::Check(format!("png: {e}")))?;
        }
        Ok(bytes)
    }
}
