//! What a context is asked for: device, validation, restricted mode, workgroup; from the
//! environment too.

use std::time::Duration;

use crate::error::{Error, Result};

use super::{DeviceInfo, DeviceType};

/// How to open a device.
#[derive(Clone, Debug)]
pub struct ContextOptions {
    /// Enable the Khronos validation layer with synchronization validation.
    pub validation: bool,
    /// `N` (index in `vkdeform info`) or a case-insensitive part of the device name.
    pub device: Option<String>,
    /// Longest wait for one submission's fence.
    pub fence_timeout: Duration,
    /// Act as the most restricted device Vulkan allows: only the format features the spec
    /// requires (no linear filtering of RGBA32F, no sparse residency), an unusual workgroup
    /// shape, 8³ bricks and a small memory budget (`VKDEFORM_RESTRICTED=1`), so that the
    /// embedded-GPU paths run on any device.
    pub restricted: bool,
    /// Workgroup shape of the grid kernels (default: chosen from the device).
    pub workgroup: Option<[u32; 3]>,
    /// Invocations per block of the block kernels (`chainmail_block.comp`; default: chosen
    /// from the device, [`block_workgroup_for`]).
    pub block_workgroup: Option<u32>,
    /// Elements along z each invocation of the dense per-element passes takes (`relax.comp`
    /// RED_BLACK and `chainmail.comp`, RUN_Z; default: chosen from the device, [`z_run_for`]).
    pub z_run: Option<u32>,
    /// Injected faults (tests; `VKDEFORM_INJECT`, see `vk::fault`).
    pub inject: super::fault::FaultPlan,
}

impl Default for ContextOptions {
    fn default() -> Self {
        Self {
            validation: validation_from_env(),
            device: None,
            fence_timeout: Duration::from_secs(120),
            restricted: restricted_from_env(),
            workgroup: None,
            block_workgroup: None,
            z_run: None,
            // A bad VKDEFORM_INJECT is refused by Context::new (it parses the variable again).
            inject: super::fault::FaultPlan::from_env().unwrap_or_default(),
        }
    }
}

/// `VKDEFORM_RESTRICTED=1` forces the most restricted mode.
pub fn restricted_from_env() -> bool {
    std::env::var("VKDEFORM_RESTRICTED").map(|v| v == "1" || v.eq_ignore_ascii_case("true")).unwrap_or(false)
}

/// The workgroup shape in restricted mode: tall and thin, unlike any default.
pub const RESTRICTED_WORKGROUP: [u32; 3] = [2, 4, 8];

/// Checks a workgroup shape for the grid kernels: 64 invocations (the inversion reduces over
/// 64), each side a power of two of at most 8 (the brick kernels stride over 8³ bricks).
pub fn check_workgroup(w: [u32; 3]) -> Result<()> {
    let ok = w.iter().all(|&s| s.is_power_of_two() && s <= 8) && w.iter().product::<u32>() == 64;
    if ok {
        Ok(())
    } else {
        Err(Error::input(
            "--workgroup",
            format!("{}x{}x{} must have 64 invocations with sides 1, 2, 4 or 8", w[0], w[1], w[2]),
        ))
    }
}

/// The workgroup shape for a device: x as wide as a subgroup allows (up to 8) so that a
/// subgroup reads along rows of the grid, then y, then z, 64 invocations in all. Lavapipe's
/// subgroups have 8 lanes: until 2026-12-22 they got 4x4x4 (8x4x2 needed 16 lanes), where a
/// subgroup spans two half rows; 8x4x2 ran its relaxation about 1.5x, the checks 1.4x and the
/// inversion 1.6x faster (docs/PERFORMANCE.md, "The grid kernels' workgroup on lavapipe").
pub fn workgroup_for(info: &DeviceInfo, restricted: bool) -> [u32; 3] {
    if restricted {
        return RESTRICTED_WORKGROUP;
    }
    if info.subgroup_size >= 8 {
        [8, 4, 2]
    } else {
        [4, 4, 4]
    }
}

/// The block kernels' invocations per 8³ block in restricted mode (the default: see
/// [`block_workgroup_for`]).
pub const RESTRICTED_BLOCK_WORKGROUP: u32 = 64;

/// Checks the block kernels' workgroup: 1 to 512 invocations (a block has 512 elements).
pub fn check_block_workgroup(n: u32) -> Result<()> {
    if (1..=512).contains(&n) {
        Ok(())
    } else {
        Err(Error::input("--block-workgroup", format!("{n} must be 1 to 512 invocations (a block has 512 elements)")))
    }
}

/// The most invocations per block a device allows the block kernels (a [n, 1, 1] workgroup;
/// Vulkan promises 128), at most 512 (a block's elements).
pub fn max_block_workgroup(info: &DeviceInfo) -> u32 {
    info.max_compute_work_group_invocations.min(info.max_compute_work_group_size[0]).min(512)
}

/// Checks the block kernels' workgroup against a device's limits (Vulkan promises 128).
pub fn check_block_workgroup_on(n: u32, info: &DeviceInfo) -> Result<()> {
    check_block_workgroup(n)?;
    let most = max_block_workgroup(info);
    if n <= most {
        Ok(())
    } else {
        Err(Error::input(
            "--block-workgroup",
            format!("{n} invocations: the device `{}` allows at most {most}", info.name),
        ))
    }
}

/// Invocations per 8³ block of the block ChainMail kernel on a CPU device (lavapipe): two of
/// its 8-lane subgroups.
pub const CPU_BLOCK_WORKGROUP: u32 = 16;

/// Invocations per block of the block kernels for a device: [`CPU_BLOCK_WORKGROUP`] (16) on a
/// CPU device, 64 on every other and in restricted mode. On lavapipe fewer invocations per
/// block are faster (a workgroup's subgroups run one after another, switching at every
/// barrier): 16 and 8 were 11-14 % faster than 64 for the 64³ bench drag (docs/PERFORMANCE.md,
/// "Invocations per block on lavapipe"). But gallivm caps the loop iterations of one
/// subgroup's run of a shader at 65 535 (LP_MAX_TGSI_LOOP_ITERATIONS) and then leaves every
/// loop early, and a subgroup's trips over a block's 512 elements and its 384 halo elements
/// shrink as the workgroup grows: with 16 the kernel's worst case (a lazily classified halo of
/// 256-voxel cells) stays under the cap (`stages::chainmail::block_loop_iterations`); so it
/// does with 8 since the block and its halo are loaded apart (2026-12-22), but 8 was not faster
/// than 16 there (docs/PERFORMANCE.md, "The block ChainMail kernel's block and halo loaded
/// apart"), and 16 is kept. The ChainMail stage takes more invocations for a scene whose
/// bound the default would pass (a large local cap); `--block-workgroup` sets it outright,
/// for measurement, and a pass cut short by the cap is an error (`LOOP_CAP_CANARY`).
pub fn block_workgroup_for(info: &DeviceInfo, restricted: bool) -> u32 {
    if restricted {
        RESTRICTED_BLOCK_WORKGROUP
    } else if info.device_type == DeviceType::Cpu {
        CPU_BLOCK_WORKGROUP
    } else {
        64
    }
}

/// The dense per-element passes' run along z on a CPU device (lavapipe).
pub const CPU_Z_RUN: u32 = 16;

/// The longest run along z `--z-run` takes.
pub const MAX_Z_RUN: u32 = 64;

/// Elements along z each invocation of the dense per-element passes (red-black relaxation, the
/// global ChainMail pass) takes, one after another: [`CPU_Z_RUN`] (16) on a CPU device, 1 on every other and in restricted mode. On
/// lavapipe every workgroup counter (its shared variables and atomics) and every read of the
/// pass's control block costs a loop over the subgroup's lanes, paid per invocation, so longer
/// runs pay it for more elements: 16 ran the 64³ bench drag's relaxation about twice as fast
/// as 1 (docs/PERFORMANCE.md, "Relaxation in runs along z; the coefficients in a uniform
/// block"). A GPU wants the invocations instead (a 128³ pass has 64 x 128 x 128 pairs of
/// elements); `--z-run` sets it for measurement.
pub fn z_run_for(info: &DeviceInfo, restricted: bool) -> u32 {
    if !restricted && info.device_type == DeviceType::Cpu {
        CPU_Z_RUN
    } else {
        1
    }
}

/// Checks a run along z: 1 to [`MAX_Z_RUN`] elements.
pub fn check_z_run(n: u32) -> Result<()> {
    if (1..=MAX_Z_RUN).contains(&n) {
        Ok(())
    } else {
        Err(Error::input("--z-run", format!("{n} must be 1 to {MAX_Z_RUN} elements")))
    }
}

/// `VKDEFORM_VALIDATION=1` switches validation on.
pub fn validation_from_env() -> bool {
    std::env::var("VKDEFORM_VALIDATION").map(|v| v == "1" || v.eq_ignore_ascii_case("true")).unwrap_or(false)
}
