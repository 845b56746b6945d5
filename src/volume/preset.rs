//! Choosing the transfer functions (optical and deformation) from the volume itself. `ct-head`
//! assumes Hounsfield units; an MRI head (u8 or u16, no negatives, an arbitrary scale) needs a
//! preset fitted to its histogram. `auto` (the demo's default) looks at the intensities and
//! says which it chose and why; `mri-head` fits to any volume.

use super::transfer::{OpticalTf, TfPoint};
use super::Volume;
use crate::error::{Error, Result};
use crate::grid::Material;

/// Presets that need the volume's intensities (resolved once it is loaded).
pub const FITTED: [&str; 2] = ["auto", "mri-head"];

/// Below this intensity lies air in Hounsfield units (-1000 HU); an MRI volume has nothing there.
const HU_AIR_BELOW: f32 = -500.0;

/// What was chosen, why, and the transfer functions.
#[derive(Clone, Debug)]
pub struct PresetChoice {
    pub name: &'static str,
    pub reason: String,
    pub tf: OpticalTf,
    pub materials: Vec<Material>,
}

/// The intensity landmarks of a head volume: the background threshold (Otsu's, between the
/// dark background and the head), the median and the 90th percentile of the head's voxels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntensityFit {
    pub min: f32,
    pub max: f32,
    /// Fraction of voxels below `HU_AIR_BELOW`.
    pub below_hu_air: f64,
    pub background: f32,
    pub soft: f32,
    pub bright: f32,
}

const BINS: usize = 1024;

impl IntensityFit {
    pub fn of(volume: &Volume) -> Result<Self> {
        let (mut min, mut max) = (f32::INFINITY, f32::NEG_INFINITY);
        let mut below = 0usize;
        for &v in &volume.data {
            min = min.min(v);
            max = max.max(v);
            below += usize::from(v < HU_AIR_BELOW);
        }
        if !(min.is_finite() && max.is_finite()) {
            return Err(Error::input("volume", "no finite intensities to fit a transfer function to"));
        }
        let width = (max - min).max(f32::MIN_POSITIVE);
        let bin = |v: f32| (((v - min) / width * BINS as f32) as usize).min(BINS - 1);
        let edge = |b: usize| min + width * b as f32 / BINS as f32;
        let mut hist = vec![0u64; BINS];
        for &v in &volume.data {
            hist[bin(v)] += 1;
        }
        // Otsu: the split that maximises the between-class variance.
        let n: u64 = hist.iter().sum();
        let total: f64 = hist.iter().enumerate().map(|(b, &c)| b as f64 * c as f64).sum();
        let (mut w0, mut s0, mut best, mut split) = (0u64, 0.0f64, -1.0f64, 1usize);
        for (b, &c) in hist.iter().enumerate().take(BINS - 1) {
            w0 += c;
            s0 += b as f64 * c as f64;
            let w1 = n - w0;
            if w0 == 0 || w1 == 0 {
                continue;
            }
            let (m0, m1) = (s0 / w0 as f64, (total - s0) / w1 as f64);
            let between = w0 as f64 * w1 as f64 * (m0 - m1) * (m0 - m1);
            if between > best {
                best = between;
                split = b + 1;
            }
        }
        // Percentiles of the voxels above the split (the head).
        let head: u64 = hist[split..].iter().sum();
        let quantile = |q: f64| {
            let target = (q * head as f64).ceil().max(1.0) as u64;
            let mut acc = 0;
            for (b, &c) in hist.iter().enumerate().skip(split) {
                acc += c;
                if acc >= target {
                    return edge(b + 1);
                }
            }
            max
        };
        Ok(Self {
            min,
            max,
            below_hu_air: below as f64 / volume.data.len().max(1) as f64,
            background: edge(split),
            soft: quantile(0.5),
            bright: quantile(0.9),
        })
    }

    /// Hounsfield units: a head CT has air around it (-1000 HU), at least 1 % of the voxels.
    pub fn looks_like_hounsfield(&self) -> bool {
        self.below_hu_air >= 0.01
    }
}

/// Resolves `requested` (`auto`, `mri-head`, or any fixed preset) for `volume`.
pub fn choose(requested: &str, volume: &Volume) -> Result<PresetChoice> {
    let fit = IntensityFit::of(volume)?;
    let range = format!("intensities {} to {}", fit.min, fit.max);
    let (name, reason) = match requested {
        "auto" if fit.looks_like_hounsfield() => (
            "ct-head",
            format!("{:.0} % of the voxels lie below {HU_AIR_BELOW}: Hounsfield units ({range})", 100.0 * fit.below_hu_air),
        ),
        "auto" => (
            "mri-head",
            format!(
                "{:.2} % of the voxels lie below {HU_AIR_BELOW}, so these are not Hounsfield units ({range}); fitted: \
                 background below {:.1} (Otsu), soft tissue to {:.1} (90th percentile of the head), bright tissue above",
                100.0 * fit.below_hu_air,
                fit.background,
                fit.bright
            ),
        ),
        "mri-head" => (
            "mri-head",
            format!(
                "requested; fitted to {range}: background below {:.1} (Otsu), soft tissue to {:.1}, bright tissue above",
                fit.background, fit.bright
            ),
        ),
        other => {
            let (tf, materials) = OpticalTf::preset(other)?;
            let name = super::transfer::PRESETS.iter().find(|&&p| p == other).copied().unwrap_or("ct-head");
            return Ok(PresetChoice { name, reason: "requested".into(), tf, materials });
        }
    };
    let (tf, materials) = match name {
        "mri-head" => mri_head(&fit),
        _ => OpticalTf::preset(name)?,
    };
    tf.validate("transfer_function")?;
    Ok(PresetChoice { name, reason, tf, materials })
}

/// A head MRI's transfer functions from its landmarks: the background transparent, a thin warm
/// veil from just above it (the skin and the fat beneath it, bright in T1), the middle of the
/// head nearly clear, the brightest tenth white and denser. Materials: the background soft and
/// loose (like air), the head's bulk soft tissue, its brightest tissue stiffer.
pub fn mri_head(f: &IntensityFit) -> (OpticalTf, Vec<Material>) {
    // Strictly increasing landmarks, whatever the histogram (a constant volume included).
    let span = (f.max - f.min).max(1.0);
    let step = span * 1e-3;
    let mut xs = [f.min, f.background, f.background + 0.35 * (f.soft - f.background), f.soft, f.bright, f.max];
    for i in 1..xs.len() {
        xs[i] = xs[i].max(xs[i - 1] + step);
    }
    let p = |value: f32, r: f32, g: f32, b: f32, alpha: f32| TfPoint { value, rgb: [r, g, b], alpha };
    let tf = OpticalTf {
        points: vec![
            p(xs[0], 0.0, 0.0, 0.0, 0.0),
            p(xs[1], 0.0, 0.0, 0.0, 0.0),
            p(xs[2], 0.93, 0.66, 0.54, 0.05),
            p(xs[3], 0.80, 0.45, 0.40, 0.01),
            p(xs[4], 0.95, 0.90, 0.80, 0.12),
            p(xs[5], 1.0, 0.98, 0.92, 0.5),
        ],
    };
    let m = |name: &str, range: Option<[f32; 2]>, amin: f32, amax: f32, shear: f32| Material {
        name: name.to_string(),
        range,
        amin,
        amax,
        shear,
        fixed: false,
    };
    let materials = vec![
        m("background", Some([xs[0] - step, xs[1]]), 0.3, 2.0, 0.6),
        m("soft tissue", Some([xs[1], xs[4]]), 0.8, 1.25, 0.15),
        m("bright tissue", None, 0.9, 1.1, 0.08),
    ];
    (tf, materials)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::phantom;
    use glam::{DVec3, UVec3};

    #[test]
    fn the_ct_phantom_is_hounsfield_and_the_mri_phantom_is_not() {
        let ct = phantom::generate("head", UVec3::splat(48), DVec3::ONE).unwrap();
        let c = choose("auto", &ct).unwrap();
        assert_eq!(c.name, "ct-head", "{}", c.reason);
        let mri = phantom::generate("mri-head", UVec3::splat(48), DVec3::ONE).unwrap();
        assert!(mri.data.iter().all(|&v| (0.0..=255.0).contains(&v)));
        let c = choose("auto", &mri).unwrap();
        assert_eq!(c.name, "mri-head");
        assert!(c.reason.contains("not Hounsfield units") && c.reason.contains("Otsu"), "{}", c.reason);
        // The fit separates the background (0..12 noise) from the head (skull 25, brain 115,
        // fat 210): Otsu's split lies between the noise and the brain, the 90th percentile of
        // the head in the bright fat.
        let f = IntensityFit::of(&mri).unwrap();
        assert!(f.background > 12.0 && f.background < 115.0, "{f:?}");
        assert!((100.0..=130.0).contains(&f.soft), "{f:?}");
        assert!(f.bright > 130.0 && f.bright <= 223.0, "{f:?}");
        // A named fixed preset is taken as asked.
        assert_eq!(choose("ct-head", &mri).unwrap().name, "ct-head");
        assert!(choose("pet", &mri).unwrap_err().to_string().contains("unknown preset"));
    }

    #[test]
    fn a_constant_volume_still_gets_a_valid_preset() {
        let v = Volume::new(UVec3::splat(4), DVec3::ONE, vec![7.0; 64], "constant").unwrap();
        let c = choose("auto", &v).unwrap();
        assert_eq!(c.name, "mri-head");
        c.tf.validate("tf").unwrap();
        crate::grid::coefficients::validate_materials(&c.materials).unwrap();
    }
}
