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
/// dark background and the head), the air around the head (what is below that threshold and
/// connected to the volume's border: in T1 the skull and the eyes' fluid are as dark as air,
/// but inside), the median and the 90th percentile of the head's voxels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntensityFit {
    pub min: f32,
    pub max: f32,
    /// Fraction of voxels below `HU_AIR_BELOW`.
    pub below_hu_air: f64,
    pub background: f32,
    /// The top of the air outside the head: its 95th percentile (the noise; the rest is the
    /// partial volume of the head's surface), a tenth of the way on to `background`. Darker
    /// voxels inside the head (bone, fluid) lie between the two.
    pub air: f32,
    pub soft: f32,
    pub bright: f32,
}

const BINS: usize = 1024;

impl IntensityFit {
    pub fn of(volume: &Volume) -> Result<Self> {
        if let Some(i) = volume.data.iter().position(|v| !v.is_finite()) {
            return Err(Error::input("volume", format!("voxel {i} is {}: intensities must be finite", volume.data[i])));
        }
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
        let background = edge(split);
        let outside = outside_air(volume, background);
        let air = if outside.is_empty() {
            min
        } else {
            let mut o = outside;
            let k = ((o.len() - 1) as f64 * 0.95) as usize;
            let (_, q, _) = o.select_nth_unstable_by(k, f32::total_cmp);
            let q = *q;
            q + 0.1 * (background - q).max(0.0)
        };
        Ok(Self {
            min,
            max,
            below_hu_air: below as f64 / volume.data.len().max(1) as f64,
            background,
            air,
            soft: quantile(0.5),
            bright: quantile(0.9),
        })
    }

    /// Hounsfield units: a head CT has air around it (-1000 HU), at least 1 % of the voxels.
    pub fn looks_like_hounsfield(&self) -> bool {
        self.below_hu_air >= 0.01
    }
}

/// The intensities of the voxels below `threshold` that connect (6-neighbours) to the volume's
/// border, the air around the head and not the dark tissue inside it, less those within two
/// voxels of the head along an axis (the partial-volume ramp of its surface).
fn outside_air(volume: &Volume, threshold: f32) -> Vec<f32> {
    let d = volume.dims;
    let (nx, ny, nz) = (d.x as usize, d.y as usize, d.z as usize);
    let idx = |x: usize, y: usize, z: usize| x + nx * (y + ny * z);
    let mut seen = vec![false; volume.data.len()];
    let mut stack = Vec::new();
    let push = |i: usize, seen: &mut Vec<bool>, stack: &mut Vec<usize>| {
        if !seen[i] && volume.data[i] < threshold {
            seen[i] = true;
            stack.push(i);
        }
    };
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                if x == 0 || y == 0 || z == 0 || x + 1 == nx || y + 1 == ny || z + 1 == nz {
                    push(idx(x, y, z), &mut seen, &mut stack);
                }
            }
        }
    }
    let mut reached = Vec::new();
    while let Some(i) = stack.pop() {
        reached.push(i);
        let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
        if x > 0 {
            push(i - 1, &mut seen, &mut stack);
        }
        if x + 1 < nx {
            push(i + 1, &mut seen, &mut stack);
        }
        if y > 0 {
            push(i - nx, &mut seen, &mut stack);
        }
        if y + 1 < ny {
            push(i + nx, &mut seen, &mut stack);
        }
        if z > 0 {
            push(i - nx * ny, &mut seen, &mut stack);
        }
        if z + 1 < nz {
            push(i + nx * ny, &mut seen, &mut stack);
        }
    }
    let strides = [1isize, nx as isize, (nx * ny) as isize];
    let extents = [nx, ny, nz];
    reached
        .into_iter()
        .filter(|&i| {
            let c = [i % nx, (i / nx) % ny, i / (nx * ny)];
            (0..3).all(|a| {
                [-2isize, -1, 1, 2].iter().all(|&k| {
                    let p = c[a] as isize + k;
                    p < 0 || p >= extents[a] as isize || seen[(i as isize + k * strides[a]) as usize]
                })
            })
        })
        .map(|i| volume.data[i])
        .collect()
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
                 air below {:.1} (connected to the border), dark tissue to {:.1} (Otsu), soft tissue above; \
                 bright from {:.1} (90th percentile of the head)",
                100.0 * fit.below_hu_air,
                fit.air,
                fit.background,
                fit.bright
            ),
        ),
        "mri-head" => (
            "mri-head",
            format!(
                "requested; fitted to {range}: air below {:.1}, dark tissue to {:.1} (Otsu), soft tissue above; bright from {:.1}",
                fit.air, fit.background, fit.bright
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
/// head nearly clear, the brightest tenth white and denser. Materials: the air around the head
/// loose, the dark tissue inside it (bone, fluid: dark in T1) stiffer, the rest soft tissue.
pub fn mri_head(f: &IntensityFit) -> (OpticalTf, Vec<Material>) {
    // Strictly increasing landmarks, whatever the histogram (a constant volume included).
    let span = (f.max - f.min).max(1.0);
    // A step that changes the value however large it is (f32 keeps 24 bits).
    let step = |x: f32| (span * 1e-3).max(x.abs() * 1e-5);
    let mut xs = [f.min, f.background, f.background + 0.35 * (f.soft - f.background), f.soft, f.bright, f.max];
    for i in 1..xs.len() {
        xs[i] = xs[i].max(xs[i - 1] + step(xs[i - 1]));
    }
    let air = f.air.clamp(xs[0] + step(xs[0]), xs[1]);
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
        m("background", Some([xs[0] - step(xs[0]), air]), 0.3, 2.0, 0.6),
        m("dark tissue", Some([air, xs[1]]), 0.9, 1.1, 0.08),
        m("soft tissue", None, 0.8, 1.25, 0.15),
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
        // The air is what is dark and outside: its cut lies between the background noise (at
        // most 12) and the skull (25 and up), which is as dark in T1 but inside the head.
        assert!(f.air > 12.0 && f.air < 25.0, "{f:?}");
        let (_, materials) = mri_head(&f);
        let class = |v: f32| materials[crate::grid::coefficients::classify(&materials, v).0].name.clone();
        assert_eq!(class(6.0), "background");
        assert_eq!(class(30.0), "dark tissue", "skull and eyes");
        assert_eq!(class(115.0), "soft tissue", "brain");
        assert_eq!(class(215.0), "soft tissue", "fat under the skin");
        // A named fixed preset is taken as asked.
        assert_eq!(choose("ct-head", &mri).unwrap().name, "ct-head");
        assert!(choose("pet", &mri).unwrap_err().to_string().contains("unknown preset"));
    }

    #[test]
    fn a_constant_volume_still_gets_a_valid_preset_at_any_offset() {
        for value in [7.0, 40000.0, -3.0e6] {
            let v = Volume::new(UVec3::splat(4), DVec3::ONE, vec![value; 64], "constant").unwrap();
            let c = choose("mri-head", &v).unwrap();
            c.tf.validate("tf").unwrap_or_else(|e| panic!("{value}: {e}"));
            crate::grid::coefficients::validate_materials(&c.materials).unwrap();
        }
        let mut nan = vec![1.0; 64];
        nan[5] = f32::NAN;
        let v = Volume { data: nan, ..Volume::new(UVec3::splat(4), DVec3::ONE, vec![1.0; 64], "nan").unwrap() };
        assert!(choose("auto", &v).unwrap_err().to_string().contains("voxel 5 is NaN"));
    }
}
