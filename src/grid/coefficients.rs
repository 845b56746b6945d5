//! Tissue coefficients: the deformation transfer function (a list of materials) and the
//! per-element ChainMail limits derived from it.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// ChainMail limits of one element, as multiples of the rest spacing.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Coefficients {
    /// Smallest allowed on-axis link length (compression), `0 <= amin <= 1`.
    pub amin: f32,
    /// Largest allowed on-axis link length (stretch), `amax >= 1`.
    pub amax: f32,
    /// Largest allowed lateral offset across a link, `shear >= 0`.
    pub shear: f32,
}

impl Coefficients {
    pub const RIGID: Coefficients = Coefficients { amin: 1.0, amax: 1.0, shear: 0.0 };

    /// The coefficients a link uses: the mean of its two elements' sets.
    #[inline]
    pub fn link(a: &Coefficients, b: &Coefficients) -> Coefficients {
        Coefficients { amin: (a.amin + b.amin) * 0.5, amax: (a.amax + b.amax) * 0.5, shear: (a.shear + b.shear) * 0.5 }
    }

    /// The interval `[lo, hi]` that component `c` of `d_e - d_n` must lie in, for the link from
    /// element `e` to its neighbour `n = e + dir * axis`, with rest spacing `h` along `axis`.
    #[inline]
    pub fn allowed_offset(&self, axis: usize, dir: i32, c: usize, h: f32) -> (f32, f32) {
        if c == axis {
            let stretch = (self.amax - 1.0) * h;
            let squeeze = (1.0 - self.amin) * h;
            if dir > 0 {
                (-stretch, squeeze)
            } else {
                (-squeeze, stretch)
            }
        } else {
            let s = self.shear * h;
            (-s, s)
        }
    }

    pub fn validate(&self, key: &str) -> Result<()> {
        let Coefficients { amin, amax, shear } = *self;
        if !(amin.is_finite() && amax.is_finite() && shear.is_finite()) {
            return Err(Error::input(
                key,
                format!("amin, amax and shear must be finite numbers, got {amin}, {amax}, {shear}"),
            ));
        }
        if !(0.0..=1.0).contains(&amin) {
            return Err(Error::input(
                &format!("{key}.amin"),
                format!("must lie in [0, 1] (a link cannot be longer than rest when most compressed), got {amin}"),
            ));
        }
        if amax < 1.0 {
            return Err(Error::input(
                &format!("{key}.amax"),
                format!("must be at least 1 (a link must be able to keep its rest length), got {amax}"),
            ));
        }
        if shear < 0.0 {
            return Err(Error::input(&format!("{key}.shear"), format!("must be at least 0, got {shear}")));
        }
        Ok(())
    }
}

/// One entry of the deformation transfer function.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    #[serde(default)]
    pub name: String,
    /// Intensity range `[lo, hi]` in the volume's units (inclusive). Omitted: matches everything.
    #[serde(default)]
    pub range: Option<[f32; 2]>,
    pub amin: f32,
    pub amax: f32,
    pub shear: f32,
    /// Elements of this material never move (anchored tissue): ChainMail and relaxation
    /// treat them like pins that do not propagate.
    #[serde(default)]
    pub fixed: bool,
}

impl Material {
    pub fn coefficients(&self) -> Coefficients {
        Coefficients { amin: self.amin, amax: self.amax, shear: self.shear }
    }

    pub fn matches(&self, value: f32) -> bool {
        match self.range {
            None => true,
            Some([lo, hi]) => value >= lo && value <= hi,
        }
    }

    /// The range as the GPU table stores it: an omitted range becomes `[-inf, +inf]`.
    pub fn range_or_all(&self) -> [f32; 2] {
        self.range.unwrap_or([f32::NEG_INFINITY, f32::INFINITY])
    }
}

/// Validates a material list, naming the offending key (`material[2].amax`).
pub fn validate_materials(materials: &[Material]) -> Result<()> {
    if materials.is_empty() {
        return Err(Error::input(
            "material",
            "at least one [[material]] is needed (the deformation transfer function)",
        ));
    }
    if materials.len() > MAX_MATERIALS {
        return Err(Error::input(
            "material",
            format!("at most {MAX_MATERIALS} materials are supported, got {}", materials.len()),
        ));
    }
    for (i, m) in materials.iter().enumerate() {
        let key = format!("material[{i}]");
        if let Some([lo, hi]) = m.range {
            if lo.is_nan() || hi.is_nan() {
                return Err(Error::input(&format!("{key}.range"), "range bounds must be numbers, got NaN"));
            }
            if lo > hi {
                return Err(Error::input(
                    &format!("{key}.range"),
                    format!("lower bound {lo} is above upper bound {hi}"),
                ));
            }
        }
        m.coefficients().validate(&key)?;
    }
    Ok(())
}

pub const MAX_MATERIALS: usize = 64;

/// Index of the material an intensity maps to: the first match wins; a value that matches no
/// material takes the last one (so a list should end with a catch-all). Returns whether it matched.
pub fn classify(materials: &[Material], value: f32) -> (usize, bool) {
    match materials.iter().position(|m| m.matches(value)) {
        Some(i) => (i, true),
        None => (materials.len() - 1, false),
    }
}

/// Per-element coefficients (and the material each came from), x fastest.
#[derive(Clone, Debug, PartialEq)]
pub struct TissueCoefficients {
    pub coeff: Vec<Coefficients>,
    pub material: Vec<u32>,
    /// Elements of a fixed material.
    pub fixed: Vec<bool>,
    /// Elements whose mean intensity matched no material range.
    pub unmatched: usize,
}

impl TissueCoefficients {
    pub fn uniform(len: usize, c: Coefficients) -> Self {
        Self { coeff: vec![c; len], material: vec![0; len], fixed: vec![false; len], unmatched: 0 }
    }

    /// Classifies box-filtered intensities through the material list.
    pub fn classify(means: &[f32], materials: &[Material]) -> Self {
        let mut coeff = Vec::with_capacity(means.len());
        let mut material = Vec::with_capacity(means.len());
        let mut fixed = Vec::with_capacity(means.len());
        let mut unmatched = 0;
        for &v in means {
            let (m, ok) = classify(materials, v);
            unmatched += usize::from(!ok);
            coeff.push(materials[m].coefficients());
            material.push(m as u32);
            fixed.push(materials[m].fixed);
        }
        Self { coeff, material, fixed, unmatched }
    }

    /// The 4 x f32 texels of `coeff.f32` and the GPU image: (amin, amax, shear, material index).
    pub fn texels(&self) -> Vec<[f32; 4]> {
        self.coeff.iter().zip(&self.material).map(|(c, &m)| [c.amin, c.amax, c.shear, m as f32]).collect()
    }

    /// From GPU texels; `materials` says which material indices are fixed.
    pub fn from_texels(texels: &[[f32; 4]], materials: &[Material]) -> Self {
        let material: Vec<u32> = texels.iter().map(|t| t[3] as u32).collect();
        Self {
            coeff: texels.iter().map(|t| Coefficients { amin: t[0], amax: t[1], shear: t[2] }).collect(),
            fixed: material.iter().map(|&m| materials.get(m as usize).map(|m| m.fixed).unwrap_or(false)).collect(),
            material,
            unmatched: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mat(range: Option<[f32; 2]>, amin: f32) -> Material {
        Material { name: String::new(), range, amin, amax: 1.5, shear: 0.2, fixed: false }
    }

    #[test]
    fn first_match_wins_and_unmatched_takes_last() {
        let ms = vec![mat(Some([0.0, 10.0]), 0.9), mat(Some([5.0, 20.0]), 0.8), mat(Some([100.0, 200.0]), 0.7)];
        assert_eq!(classify(&ms, 7.0), (0, true));
        assert_eq!(classify(&ms, 15.0), (1, true));
        assert_eq!(classify(&ms, 50.0), (2, false));
    }

    #[test]
    fn link_box_matches_rule() {
        let c = Coefficients { amin: 0.5, amax: 2.0, shear: 0.25 };
        // e -> n in +x: d_e - d_n in [-(amax-1)h, (1-amin)h]
        assert_eq!(c.allowed_offset(0, 1, 0, 2.0), (-2.0, 1.0));
        assert_eq!(c.allowed_offset(0, -1, 0, 2.0), (-1.0, 2.0));
        assert_eq!(c.allowed_offset(0, 1, 1, 2.0), (-0.5, 0.5));
    }

    #[test]
    fn invalid_coefficients_name_the_key() {
        let e = Coefficients { amin: 1.2, amax: 2.0, shear: 0.0 }.validate("material[3]").unwrap_err();
        assert!(e.to_string().contains("material[3].amin"), "{e}");
        let e = Coefficients { amin: 0.5, amax: 0.9, shear: 0.0 }.validate("material[0]").unwrap_err();
        assert!(e.to_string().contains("material[0].amax"), "{e}");
        let e = Coefficients { amin: 0.5, amax: 1.0, shear: -1.0 }.validate("material[1]").unwrap_err();
        assert!(e.to_string().contains("material[1].shear"), "{e}");
        let e = Coefficients { amin: f32::NAN, amax: 1.0, shear: 0.0 }.validate("material[1]").unwrap_err();
        assert!(e.to_string().contains("finite"), "{e}");
    }
}
