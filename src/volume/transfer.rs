//! Transfer functions: the optical one (intensity to colour and opacity, piecewise linear) and
//! presets that pair it with a deformation transfer function (the material list).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::grid::Material;

/// Opacity in a transfer function is per this length of model space (about one voxel of a
/// 256-voxel volume); the renderer converts it to an extinction coefficient.
pub const OPACITY_UNIT_LENGTH: f32 = 1.0 / 256.0;

/// One point: intensity, linear RGB in [0, 1], opacity in [0, 1] per `OPACITY_UNIT_LENGTH`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TfPoint {
    pub value: f32,
    pub rgb: [f32; 3],
    pub alpha: f32,
}

/// A piecewise-linear optical transfer function; constant beyond its first and last points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OpticalTf {
    pub points: Vec<TfPoint>,
}

pub const PRESETS: [&str; 1] = ["ct-head"];

impl OpticalTf {
    /// From `[value, r, g, b, alpha]` rows (the scene file's form), checked.
    pub fn from_rows(rows: &[[f32; 5]], key: &str) -> Result<Self> {
        let tf = Self {
            points: rows.iter().map(|r| TfPoint { value: r[0], rgb: [r[1], r[2], r[3]], alpha: r[4] }).collect(),
        };
        tf.validate(key)?;
        Ok(tf)
    }

    pub fn validate(&self, key: &str) -> Result<()> {
        if self.points.len() < 2 {
            return Err(Error::input(key, "a transfer function needs at least two points"));
        }
        for (i, p) in self.points.iter().enumerate() {
            let all = [p.value, p.rgb[0], p.rgb[1], p.rgb[2], p.alpha];
            if all.iter().any(|v| !v.is_finite()) {
                return Err(Error::input(&format!("{key}[{i}]"), format!("must be finite numbers, got {all:?}")));
            }
            if p.rgb.iter().chain([&p.alpha]).any(|v| !(0.0..=1.0).contains(v)) {
                return Err(Error::input(
                    &format!("{key}[{i}]"),
                    format!("colour and alpha must lie in [0, 1], got {all:?}"),
                ));
            }
            if i > 0 && !(p.value > self.points[i - 1].value) {
                return Err(Error::input(
                    &format!("{key}[{i}]"),
                    format!(
                        "points must be in increasing order of value: {} follows {}",
                        p.value,
                        self.points[i - 1].value
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The intensity range the table covers: first to last point.
    pub fn domain(&self) -> (f32, f32) {
        (self.points[0].value, self.points[self.points.len() - 1].value)
    }

    /// (r, g, b, alpha) at intensity `v`.
    pub fn eval(&self, v: f32) -> [f32; 4] {
        let p = &self.points;
        if !(v > p[0].value) {
            let a = p[0];
            return [a.rgb[0], a.rgb[1], a.rgb[2], a.alpha];
        }
        for w in p.windows(2) {
            if v <= w[1].value {
                let t = (v - w[0].value) / (w[1].value - w[0].value);
                let l = |a: f32, b: f32| a + (b - a) * t;
                return [
                    l(w[0].rgb[0], w[1].rgb[0]),
                    l(w[0].rgb[1], w[1].rgb[1]),
                    l(w[0].rgb[2], w[1].rgb[2]),
                    l(w[0].alpha, w[1].alpha),
                ];
            }
        }
        let z = p[p.len() - 1];
        [z.rgb[0], z.rgb[1], z.rgb[2], z.alpha]
    }

    /// `n` samples over the domain, entry `i` at `lo + i / (n - 1) * (hi - lo)` (the 1D lookup
    /// table the shaders sample; texel centres at the samples).
    pub fn table(&self, n: usize) -> Vec<[f32; 4]> {
        let (lo, hi) = self.domain();
        (0..n).map(|i| self.eval(lo + (hi - lo) * i as f32 / (n - 1) as f32)).collect()
    }

    /// A preset: the optical TF and its matching deformation TF (materials).
    pub fn preset(name: &str) -> Result<(OpticalTf, Vec<Material>)> {
        match name {
            "ct-head" => Ok(ct_head()),
            _ if super::preset::FITTED.contains(&name) => Err(Error::input(
                "transfer_function.preset",
                format!("`{name}` is fitted to the volume's intensities: resolve it with the volume loaded"),
            )),
            _ => Err(Error::input(
                "transfer_function.preset",
                format!(
                    "unknown preset `{name}`; available: {}, and {} (fitted to the volume)",
                    PRESETS.join(", "),
                    super::preset::FITTED.join(", ")
                ),
            )),
        }
    }
}

/// Air transparent; skin and fat (about -500 to 0 HU) a thin warm veil; brain and other soft
/// tissue (0 to 150 HU) clear; bone (from 250 HU) white and dense. Works for the head
/// phantom and the Cranium CT (Hounsfield units).
fn ct_head() -> (OpticalTf, Vec<Material>) {
    let p = |value: f32, r: f32, g: f32, b: f32, alpha: f32| TfPoint { value, rgb: [r, g, b], alpha };
    let tf = OpticalTf {
        points: vec![
            p(-1024.0, 0.0, 0.0, 0.0, 0.0),
            p(-600.0, 0.0, 0.0, 0.0, 0.0),
            p(-350.0, 0.93, 0.66, 0.54, 0.06),
            p(-60.0, 0.90, 0.60, 0.50, 0.03),
            p(0.0, 0.75, 0.35, 0.30, 0.0),
            p(150.0, 0.75, 0.35, 0.30, 0.0),
            p(250.0, 0.95, 0.90, 0.80, 0.15),
            p(1000.0, 1.0, 0.98, 0.92, 0.8),
            p(3000.0, 1.0, 1.0, 1.0, 0.95),
        ],
    };
    let m = |name: &str, range: [f32; 2], amin: f32, amax: f32, shear: f32| Material {
        name: name.to_string(),
        range: Some(range),
        amin,
        amax,
        shear,
        fixed: false,
    };
    let materials = vec![
        m("air", [-4000.0, -400.0], 0.3, 2.0, 0.6),
        m("skin and soft tissue", [-400.0, 250.0], 0.8, 1.25, 0.15),
        Material { range: None, ..m("bone", [250.0, 4000.0], 0.97, 1.03, 0.02) },
    ];
    (tf, materials)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eval_is_piecewise_linear_and_clamped() {
        let tf = OpticalTf::from_rows(&[[0.0, 0.0, 0.0, 0.0, 0.0], [10.0, 1.0, 0.5, 0.0, 0.5]], "tf").unwrap();
        assert_eq!(tf.eval(5.0), [0.5, 0.25, 0.0, 0.25]);
        assert_eq!(tf.eval(-3.0), [0.0; 4]);
        assert_eq!(tf.eval(20.0), [1.0, 0.5, 0.0, 0.5]);
        assert_eq!(tf.table(3)[1], [0.5, 0.25, 0.0, 0.25]);
    }

    #[test]
    fn points_out_of_order_are_refused_by_index() {
        let e = OpticalTf::from_rows(
            &[[0.0, 0.0, 0.0, 0.0, 0.0], [10.0, 1.0, 0.5, 0.0, 0.5], [5.0, 0.0, 0.0, 0.0, 0.0]],
            "tf.points",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("tf.points[2]") && e.contains("increasing"), "{e}");
        let e = OpticalTf::from_rows(&[[0.0, 0.0, 0.0, 0.0, 1.5], [1.0; 5]], "tf.points").unwrap_err().to_string();
        assert!(e.contains("[0, 1]"), "{e}");
    }

    #[test]
    fn ct_head_preset_is_valid() {
        let (tf, materials) = OpticalTf::preset("ct-head").unwrap();
        tf.validate("preset").unwrap();
        crate::grid::coefficients::validate_materials(&materials).unwrap();
        assert_eq!(tf.eval(-1000.0)[3], 0.0, "air is transparent");
        assert!(tf.eval(1000.0)[3] > 0.5, "bone is dense");
    }
}
