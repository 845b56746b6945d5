//! CPU references, plain Rust without Vulkan. Every GPU kernel is checked against one of these.
//!
//! - [`parallel`]: the GPU's parallel inverted ChainMail rule, pass for pass.
//! - [`block`]: the same rule iterated to a local fixed point inside 8³ blocks per pass.
//! - [`gibson`]: Gibson's sequential ChainMail (sponsor-only box, FIFO list, fixed order).
//! - [`ldf`]: largest-displacement-first sequential ChainMail (Schill), a per-axis Dijkstra.
//! - [`closed_form`]: the exact equilibrium of one grab in homogeneous material.
//! - [`constraints`]: link-constraint violations of a field.
//! - [`relax`]: relaxation (median and Gibson's rules), pass for pass.
//! - [`relax_block`]: relaxation in 8³ blocks, one block colour per pass, sweeps inside each.
//! - [`invert`]: inversion of the forward grid (fixed point, damped, Newton), with its statistics.
//! - [`preintegrate`]: the pre-integration table of the optical transfer function.
//! - [`raymarch`]: a ray-marching renderer and the drag's collision pick.
//! - [`occupancy`]: empty-space skipping through the deformation (zero runs, cells, leaps).
//! - [`sample`]: trilinear lookups with texel centres at cell centres, clamped at the edges.
//! - [`tissue`]: the box filter behind the tissue coefficients.

pub mod block;
pub mod closed_form;
pub mod constraints;
pub mod gibson;
pub mod invert;
pub mod ldf;
pub mod occupancy;
pub mod parallel;
pub mod preintegrate;
pub mod raymarch;
pub mod relax;
pub mod relax_block;
pub mod sample;
pub mod tissue;

pub use constraints::{violations, ViolationReport};
pub use parallel::{
    parallel_chainmail, parallel_chainmail_over, run_passes, ChainMailReport, ChainMailSchedule, ChainMailSettings,
    PassReport,
};
