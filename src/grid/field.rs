//! A displacement field on the CPU: one 4 x f32 texel per element, as the GPU stores it.
//!
//! `xyz` is the displacement in model units. `w` holds flags as the bits of a `u32`:
//! bit 31 marks an element pinned by the active grab, bit 30 one whose material is fixed (it
//! never moves), bits 0..=29 the global ChainMail pass in which the element last moved
//! (0 = never).

use glam::{UVec3, Vec3};

use super::GridGeometry;

pub const PINNED_BIT: u32 = 1 << 31;
pub const FIXED_BIT: u32 = 1 << 30;
/// Pinned or fixed: the element is held where it is.
pub const HELD_BITS: u32 = PINNED_BIT | FIXED_BIT;
pub const PASS_MASK: u32 = FIXED_BIT - 1;

#[derive(Clone, Debug, PartialEq)]
pub struct DisplacementField {
    pub geometry: GridGeometry,
    pub texels: Vec<[f32; 4]>,
}

impl DisplacementField {
    pub fn at_rest(geometry: GridGeometry) -> Self {
        Self { geometry, texels: vec![[0.0; 4]; geometry.len()] }
    }

    pub fn from_texels(geometry: GridGeometry, texels: Vec<[f32; 4]>) -> Self {
        assert_eq!(texels.len(), geometry.len(), "texel count must match the grid");
        Self { geometry, texels }
    }

    #[inline]
    pub fn displacement(&self, index: usize) -> Vec3 {
        let t = self.texels[index];
        Vec3::new(t[0], t[1], t[2])
    }

    #[inline]
    pub fn set_displacement(&mut self, index: usize, d: Vec3) {
        let t = &mut self.texels[index];
        t[0] = d.x;
        t[1] = d.y;
        t[2] = d.z;
    }

    #[inline]
    pub fn flags(&self, index: usize) -> u32 {
        self.texels[index][3].to_bits()
    }

    #[inline]
    pub fn set_flags(&mut self, index: usize, flags: u32) {
        self.texels[index][3] = f32::from_bits(flags);
    }

    #[inline]
    pub fn is_pinned(&self, index: usize) -> bool {
        self.flags(index) & PINNED_BIT != 0
    }

    /// Pinned or of a fixed material: never moved by ChainMail or relaxation.
    #[inline]
    pub fn is_held(&self, index: usize) -> bool {
        self.flags(index) & HELD_BITS != 0
    }

    /// Sets the fixed bit of every element whose entry in `fixed` is true (and clears the rest).
    pub fn set_fixed(&mut self, fixed: &[bool]) {
        for (i, &f) in fixed.iter().enumerate() {
            let flags = self.flags(i) & !FIXED_BIT;
            self.set_flags(i, if f { flags | FIXED_BIT } else { flags });
        }
    }

    /// Element positions, rest plus displacement.
    pub fn position(&self, i: UVec3) -> Vec3 {
        self.geometry.rest_position(i) + self.displacement(self.geometry.index(i))
    }

    pub fn pinned(&self) -> Vec<UVec3> {
        (0..self.texels.len()).filter(|&i| self.is_pinned(i)).map(|i| self.geometry.coord(i)).collect()
    }

    /// Pins `elements` and adds `mv` to their displacement; `release` first clears all pins.
    pub fn grab(&mut self, elements: &[UVec3], mv: Vec3, release: bool) {
        if release {
            for i in 0..self.texels.len() {
                let f = self.flags(i);
                self.set_flags(i, f & !PINNED_BIT);
            }
        }
        for &e in elements {
            let i = self.geometry.index(e);
            let d = self.displacement(i) + mv;
            self.set_displacement(i, d);
            let f = self.flags(i);
            self.set_flags(i, f | PINNED_BIT);
        }
    }

    /// Largest absolute displacement component, in units of the smallest rest spacing.
    pub fn max_displacement_h(&self) -> f64 {
        let h = self.geometry.spacing().min_element() as f64;
        self.texels.iter().map(|t| t[0].abs().max(t[1].abs()).max(t[2].abs()) as f64).fold(0.0, f64::max) / h
    }

    /// Whether any displacement component is NaN or infinite.
    pub fn has_non_finite(&self) -> bool {
        self.texels.iter().any(|t| !(t[0].is_finite() && t[1].is_finite() && t[2].is_finite()))
    }
}
