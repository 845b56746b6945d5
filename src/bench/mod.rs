//! Benchmarks behind `vkdeform bench`: the per-stage profile (`profile`), the paper's Table 1
//! (`table1`), and bricked against dense grids (`bricks`). Each result records where it came
//! from (`Provenance`): device, driver, build profile and command line.

pub mod bricks;
pub mod copy;
pub mod layouts;
pub mod process;
pub mod profile;
pub mod skipping;
pub mod soak;
pub mod table1;
pub mod tradeoff;

pub use bricks::{BricksBench, BricksRun};

use serde::Serialize;

use crate::vk::Context;

/// Where a figure comes from.
#[derive(Clone, Debug, Serialize)]
pub struct Provenance {
    pub device: String,
    pub device_type: String,
    pub driver: String,
    pub api_version: String,
    /// `release` or `debug` (of this binary).
    pub profile: &'static str,
    pub command: String,
    pub vkdeform_version: &'static str,
    /// Seconds since the Unix epoch when the record was made.
    pub unix_time: u64,
    /// The grid kernels' workgroup shape, and whether restricted mode was on.
    pub workgroup: [u32; 3],
    pub restricted: bool,
}

impl Provenance {
    pub fn of(ctx: &Context) -> Self {
        let i = ctx.info();
        Self {
            device: i.name.clone(),
            device_type: i.device_type.to_string(),
            driver: format!("{} {}", i.driver_name, i.driver_info),
            api_version: i.api_version.clone(),
            profile: if cfg!(debug_assertions) { "debug" } else { "release" },
            command: std::env::args().collect::<Vec<_>>().join(" "),
            vkdeform_version: env!("CARGO_PKG_VERSION"),
            unix_time: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            workgroup: ctx.workgroup(),
            restricted: ctx.restricted(),
        }
    }
}
