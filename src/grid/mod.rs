//! The deformation grid's geometry: model space, element indices, rest positions.
//!
//! Model space is the volume's physical extent scaled so that its longest axis has length 1
//! (the box `B`). A grid of `n = (nx, ny, nz)` elements spans `B`; element `(i, j, k)` rests at
//! the cell centre `((i + .5) / nx * Bx, ...)` and the rest spacing is `h_a = B_a / n_a`.

pub mod brick_audit;
pub mod bricks;
pub mod coefficients;
pub mod field;
pub mod forward;
pub mod inverse;

pub use coefficients::{Coefficients, Material, TissueCoefficients, MAX_MATERIALS};
pub use field::DisplacementField;
pub use forward::ForwardGrid;
pub use inverse::InverseGrid;

use glam::{DVec3, UVec3, Vec3};

use crate::error::{Error, Result};

/// The volume's physical extent normalised so that its longest axis is 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModelBox {
    pub extent: Vec3,
}

impl ModelBox {
    /// `physical` is the volume's size in millimetres (dims times spacing) on each axis.
    pub fn from_physical(physical: DVec3) -> Result<Self> {
        if !physical.is_finite() || physical.min_element() <= 0.0 {
            return Err(Error::input(
                "volume.spacing",
                format!("physical extent must be finite and positive, got {physical:?}"),
            ));
        }
        let longest = physical.max_element();
        Ok(Self { extent: (physical / longest).as_vec3() })
    }

    pub fn unit() -> Self {
        Self { extent: Vec3::ONE }
    }

    pub fn contains(&self, p: Vec3) -> bool {
        p.is_finite() && p.cmpge(Vec3::ZERO).all() && p.cmple(self.extent).all()
    }
}

/// Element counts of a grid together with the box it spans.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridGeometry {
    pub dims: UVec3,
    pub model_box: ModelBox,
}

impl GridGeometry {
    pub fn new(dims: UVec3, model_box: ModelBox) -> Result<Self> {
        if dims.min_element() == 0 {
            return Err(Error::input("grid.dims", format!("every dimension must be at least 1, got {dims}")));
        }
        let count = dims.x as u64 * dims.y as u64 * dims.z as u64;
        if count > u32::MAX as u64 / 2 {
            return Err(Error::input("grid.dims", format!("{dims} has {count} elements, more than 2^31")));
        }
        Ok(Self { dims, model_box })
    }

    /// Rest spacing `h_a = B_a / n_a`.
    pub fn spacing(&self) -> Vec3 {
        self.model_box.extent / self.dims.as_vec3()
    }

    pub fn len(&self) -> usize {
        self.dims.x as usize * self.dims.y as usize * self.dims.z as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Linear index, x fastest.
    #[inline]
    pub fn index(&self, i: UVec3) -> usize {
        (i.x as usize) + self.dims.x as usize * ((i.y as usize) + self.dims.y as usize * i.z as usize)
    }

    #[inline]
    pub fn coord(&self, index: usize) -> UVec3 {
        let nx = self.dims.x as usize;
        let ny = self.dims.y as usize;
        UVec3::new((index % nx) as u32, ((index / nx) % ny) as u32, (index / (nx * ny)) as u32)
    }

    /// Rest position of element `i`, at the cell centre.
    pub fn rest_position(&self, i: UVec3) -> Vec3 {
        (i.as_vec3() + 0.5) * self.spacing()
    }

    /// The eight elements nearest a model-space point: `floor(at / h - 0.5) + {0, 1}` on each
    /// axis, clamped into the grid. Duplicates (on a grid one element thick) are removed.
    pub fn nearest_eight(&self, at: Vec3) -> Vec<UVec3> {
        let base = (at / self.spacing() - 0.5).floor();
        let mut out = Vec::with_capacity(8);
        for dz in 0..2 {
            for dy in 0..2 {
                for dx in 0..2 {
                    let c = base + Vec3::new(dx as f32, dy as f32, dz as f32);
                    let max = (self.dims - 1).as_vec3();
                    let c = c.clamp(Vec3::ZERO, max).as_uvec3();
                    if !out.contains(&c) {
                        out.push(c);
                    }
                }
            }
        }
        out
    }

    /// The up to six face neighbours of `i`, as (axis, direction, neighbour index).
    pub fn neighbours(&self, i: UVec3) -> impl Iterator<Item = (usize, i32, UVec3)> + '_ {
        (0..3).flat_map(move |axis| {
            [-1i32, 1].into_iter().filter_map(move |dir| {
                let c = i[axis] as i64 + dir as i64;
                if c < 0 || c >= self.dims[axis] as i64 {
                    None
                } else {
                    let mut n = i;
                    n[axis] = c as u32;
                    Some((axis, dir, n))
                }
            })
        })
    }
}

/// An axis-aligned block of element indices, `min` inclusive, `max` exclusive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Region {
    pub min: UVec3,
    pub max: UVec3,
}

impl Region {
    pub const EMPTY: Region = Region { min: UVec3::MAX, max: UVec3::ZERO };

    pub fn is_empty(&self) -> bool {
        self.min.cmpge(self.max).any()
    }

    pub fn include(&mut self, i: UVec3) {
        self.min = self.min.min(i);
        self.max = self.max.max(i + 1);
    }

    pub fn union(&self, other: &Region) -> Region {
        if self.is_empty() {
            return *other;
        }
        if other.is_empty() {
            return *self;
        }
        Region { min: self.min.min(other.min), max: self.max.max(other.max) }
    }

    /// Grown by one element on every side and clamped into `dims`.
    pub fn grown(&self, dims: UVec3) -> Region {
        if self.is_empty() {
            return *self;
        }
        Region { min: self.min.saturating_sub(UVec3::ONE), max: (self.max + 1).min(dims) }
    }

    pub fn contains(&self, i: UVec3) -> bool {
        i.cmpge(self.min).all() && i.cmplt(self.max).all()
    }

    pub fn extent(&self) -> UVec3 {
        if self.is_empty() {
            UVec3::ZERO
        } else {
            self.max - self.min
        }
    }
}

/// Distance used by tests and reports: a model-space length in units of the rest spacing.
pub fn in_units_of_h(value: f32, h: f32) -> f64 {
    value as f64 / h as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_box_longest_axis_is_one() {
        let b = ModelBox::from_physical(DVec3::new(256.0 * 0.957, 256.0 * 0.957, 108.0 * 1.5)).unwrap();
        assert_eq!(b.extent.x, 1.0);
        assert!((b.extent.z - 162.0 / 244.992).abs() < 1e-6);
    }

    #[test]
    fn rest_positions_are_cell_centres() {
        let g = GridGeometry::new(UVec3::new(4, 2, 1), ModelBox::unit()).unwrap();
        assert_eq!(g.spacing(), Vec3::new(0.25, 0.5, 1.0));
        assert_eq!(g.rest_position(UVec3::new(0, 0, 0)), Vec3::new(0.125, 0.25, 0.5));
        assert_eq!(g.rest_position(UVec3::new(3, 1, 0)), Vec3::new(0.875, 0.75, 0.5));
        assert_eq!(g.index(UVec3::new(3, 1, 0)), 7);
        assert_eq!(g.coord(7), UVec3::new(3, 1, 0));
    }

    #[test]
    fn nearest_eight_clamps_into_grid() {
        let g = GridGeometry::new(UVec3::splat(8), ModelBox::unit()).unwrap();
        let e = g.nearest_eight(Vec3::splat(0.5));
        assert_eq!(e.len(), 8);
        assert!(e.contains(&UVec3::splat(3)) && e.contains(&UVec3::splat(4)));
        let corner = g.nearest_eight(Vec3::ZERO);
        assert_eq!(corner, vec![UVec3::ZERO]);
        let thin = GridGeometry::new(UVec3::new(1, 8, 8), ModelBox::unit()).unwrap();
        assert_eq!(thin.nearest_eight(Vec3::splat(0.5)).len(), 4);
    }

    #[test]
    fn region_grows_and_clamps() {
        let mut r = Region::EMPTY;
        assert!(r.is_empty());
        r.include(UVec3::new(0, 3, 7));
        let g = r.grown(UVec3::splat(8));
        assert_eq!(g, Region { min: UVec3::new(0, 2, 6), max: UVec3::new(2, 5, 8) });
    }

    #[test]
    fn zero_dims_are_refused_by_name() {
        let e = GridGeometry::new(UVec3::new(0, 4, 4), ModelBox::unit()).unwrap_err();
        assert!(e.to_string().contains("grid.dims"), "{e}");
    }
}

/// Storage of the inverse grid's texels (a scene's `grid.precision`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// RGBA32F.
    #[default]
    F32,
    /// RGBA16F.
    F16,
}

impl Precision {
    /// Bytes of one texel of the inverse grid.
    pub fn inverse_texel_bytes(self) -> u64 {
        match self {
            Precision::F32 => 16,
            Precision::F16 => 8,
        }
    }
}
