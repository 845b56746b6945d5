//! The render resolution while the user drags or orbits: chosen, frame by frame, to hold a
//! frame budget (`--fps`); full resolution again once the input rests.
//!
//! A render's time grows with its pixels, so with `s` the scale of each side, the render of the
//! last frame took `r` ms and everything else in it `o` ms, the scale that fits the budget `b`
//! is `s sqrt((b - o) / r)`. The controller moves halfway there (in the logarithm) each frame,
//! so that one noisy frame does not swing it, and quantises the sides to multiples of 8 so that
//! the render targets are not made again for every small change.

/// Smallest side rendered while interacting.
pub const MIN_SIDE: u32 = 32;

#[derive(Clone, Debug)]
pub struct InteractiveResolution {
    /// Frames per second to hold while interacting.
    pub fps: f32,
    scale: f32,
}

impl InteractiveResolution {
    pub fn new(fps: f32) -> Self {
        Self { fps, scale: 0.5 }
    }

    /// The scale of each side the controller holds now.
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// The size to render at while interacting, for the full size `full`.
    pub fn size(&self, full: [u32; 2]) -> [u32; 2] {
        full.map(|n| {
            let lo = MIN_SIDE.min(n);
            (((n as f32 * self.scale) / 8.0).round() as u32 * 8).clamp(lo, n)
        })
    }

    /// After an interactive frame: its whole wall time and its render's time, in ms.
    pub fn update(&mut self, frame_ms: f64, render_ms: f64) {
        if !(frame_ms.is_finite() && render_ms.is_finite() && render_ms > 0.0) {
            return;
        }
        let budget = 1000.0 / self.fps.max(0.1) as f64;
        let other = (frame_ms - render_ms).max(0.0);
        // At least a tenth of the budget for the render, even when the rest overruns it.
        let room = (budget - other).max(budget * 0.1);
        let ideal = self.scale as f64 * (room / render_ms).sqrt();
        let next = (self.scale as f64 * ideal).sqrt();
        self.scale = (next as f32).clamp(1.0 / 64.0, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A render costing `k` ms per pixel and `other` ms of other work per frame.
    fn settle(fps: f32, full: u32, k: f64, other: f64) -> (InteractiveResolution, f64) {
        let mut c = InteractiveResolution::new(fps);
        let mut frame = 0.0;
        for _ in 0..30 {
            let [w, h] = c.size([full, full]);
            let render = k * (w * h) as f64;
            frame = render + other;
            c.update(frame, render);
        }
        (c, frame)
    }

    #[test]
    fn the_resolution_settles_where_the_frame_fits_the_budget() {
        // Full 512² costs 200 ms; 10 ms of other work; 15 fps is 66.7 ms: the render gets
        // 56.7 ms, a scale of sqrt(56.7 / 200) = 0.53, sides near 272.
        let (c, frame) = settle(15.0, 512, 200.0 / (512.0 * 512.0), 10.0);
        let [w, _] = c.size([512, 512]);
        assert!((264..=280).contains(&w), "side {w}");
        assert!((frame - 1000.0 / 15.0).abs() < 1000.0 / 15.0 * 0.1, "frame {frame} ms");
        // Cheap renders: full resolution.
        let (c, _) = settle(15.0, 512, 1e-6, 1.0);
        assert_eq!(c.size([512, 512]), [512, 512]);
        // Other work over the budget: the render still gets a tenth of it, 6.7 ms, a scale
        // of sqrt(6.7 / 200) = 0.18, sides near 96.
        let (c, _) = settle(15.0, 512, 200.0 / (512.0 * 512.0), 500.0);
        let [w, _] = c.size([512, 512]);
        assert!((88..=104).contains(&w), "side {w}");
        // Far over: the smallest side, not zero; a window smaller than that keeps its size.
        let (c, _) = settle(15.0, 512, 1.0, 500.0);
        assert_eq!(c.size([512, 512]), [MIN_SIDE, MIN_SIDE]);
        assert_eq!(c.size([20, 600]), [20, MIN_SIDE]);
    }

    #[test]
    fn one_bad_frame_moves_the_scale_only_halfway() {
        let mut c = InteractiveResolution::new(10.0);
        let before = c.scale();
        // 100 ms budget, the render took 4x its room: the ideal scale halves, the
        // controller goes to 1/sqrt(2) of where it was.
        c.update(400.0, 400.0);
        assert!((c.scale() / before - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-4, "{}", c.scale());
        c.update(f64::NAN, 1.0);
        assert!((c.scale() / before - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-4);
    }
}
