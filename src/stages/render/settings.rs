//! What a frame is rendered with: the mode, the inverse lookup, the settings; table sizes.

use serde::{Deserialize, Serialize};

/// Entries of the optical TF's 1D table and of the pre-integration table's side.
pub const TF_TABLE: usize = 256;
pub const PREINT_TABLE: usize = 256;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RenderMode {
    /// View-aligned slices, pre-integrated (the paper's).
    #[default]
    Slices,
    /// Ray casting in a compute shader, for comparison.
    Raycast,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InverseFilter {
    /// The sampler's trilinear filtering (needs linear filtering of RGBA32F).
    #[default]
    Hardware,
    /// Eight texel fetches and trilinear weights in the shader.
    Manual,
}

/// How to render one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    pub width: u32,
    pub height: u32,
    /// Sample spacing (model units): the slices' distance and the ray step.
    pub slab: f32,
    pub illumination: bool,
    pub mode: RenderMode,
    pub inverse_filter: InverseFilter,
    /// Look up the inverse grid (false: the undeformed volume).
    pub deform: bool,
    /// Empty-space skipping through the deformation: the ray caster leaps over empty cells,
    /// the slices are clipped to the cells that may show something. The image is the same.
    pub skip: bool,
}

/// IEEE half to single precision.
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match exp {
        0 if mant == 0 => sign,
        0 => {
            // Subnormal: normalise.
            let mut e = 127 - 15 + 1;
            let mut m = mant;
            while m & 0x400 == 0 {
                m <<= 1;
                e -= 1;
            }
            sign | (e << 23) | ((m & 0x3ff) << 13)
        }
        31 => sign | 0x7f80_0000 | (mant << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::f16_to_f32;

    #[test]
    fn halves_convert() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 5.960_464_5e-8);
        assert!(f16_to_f32(0x7c00).is_infinite());
    }
}
