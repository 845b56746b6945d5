//! The pipeline's stages, one file each. A stage file names its shader; the shader names its
//! bindings in the same order as the stage's descriptor set.
//!
//! - [`tissue`]: tissue coefficients (box filter + deformation transfer function), `tissue.comp`
//! - [`manipulate`]: stage 1, grabbing grid elements, `grab.comp`
//! - [`chainmail`]: stage 2, the parallel ChainMail rule, `chainmail.comp` + `chainmail_step.comp`
//! - [`relax`]: stage 3, relaxation (median or Gibson's rule), `relax.comp`
//! - [`invert`]: stage 4, inversion of the forward grid, `invert.comp` + `invert_reduce.comp`
//! - [`check`]: link-constraint residuals and folds, `violation.comp`
//! - [`passes`]: the GPU-driven pass loop shared by ChainMail and relaxation, `pass_step.comp`

pub mod chainmail;
pub mod check;
pub mod invert;
pub mod manipulate;
pub mod passes;
pub mod relax;
pub mod render;
pub mod tissue;

use glam::UVec3;

/// Groups of `local` invocations covering `extent` elements. The grid kernels' workgroup shape
/// is the device's (`Context::workgroup`, a specialization constant of each shader).
pub fn groups_for(extent: UVec3, local: [u32; 3]) -> [u32; 3] {
    let l = UVec3::from_array(local);
    ((extent + l - 1) / l).to_array()
}

use crate::grid::bricks::BrickPool;
use crate::vk::{Bound, Named, Shader};

/// A grid kernel's SPIR-V and specialization constants: the dense shader with the workgroup
/// size, or its BRICKED variant with the pool's brick size and atlas layout too.
pub(crate) fn grid_kernel(
    ctx: &crate::vk::Context,
    pool: Option<&BrickPool>,
    dense: &'static Shader,
    bricked: &'static Shader,
) -> (&'static Shader, Vec<u32>) {
    match pool {
        None => (dense, ctx.workgroup().to_vec()),
        Some(p) => (bricked, p.layout.spec(ctx.workgroup()).to_vec()),
    }
}

/// Resources of a grid kernel, with the page table and bookkeeping appended when bricked.
pub(crate) fn with_pool<'a>(pool: Option<&'a BrickPool>, mut bound: Vec<Named<'a>>) -> Vec<Named<'a>> {
    if let Some(p) = pool {
        bound.extend([("page_table", Bound::StorageImage(&p.page)), ("Bricks", Bound::StorageBuffer(&p.bricks))]);
    }
    bound
}
