//! Settings chosen from what the device reports, for the defaults a scene leaves open: the
//! inverse grid's precision, how the renderer interpolates it, the kernels' workgroup shape,
//! the brick side and the memory budget. Embedded and integrated GPUs (little memory shared
//! with the CPU, bandwidth-bound) get half-precision inverse grids, 8³ bricks and a budget of a
//! quarter of their device-local heap; `ContextOptions::restricted` forces the most restricted
//! choices on any device. `vkdeform info` prints the choice and why.

use serde::Serialize;

use crate::scene::{Precision, Scene};
use crate::stages::render::InverseFilter;
use crate::vk::{ApiPath, Context, DeviceInfo, DeviceType};

pub use crate::grid::bricks::DEFAULT_MEMORY_BUDGET_MIB;

#[derive(Clone, Debug, Serialize)]
pub struct DeviceSettings {
    /// `discrete`, `integrated or embedded`, `cpu` or `restricted (forced)`.
    pub class: &'static str,
    pub inverse_precision: Precision,
    /// How the renderer interpolates an inverse grid of that precision.
    pub inverse_filter: InverseFilter,
    pub workgroup: [u32; 3],
    /// Invocations per 8³ block of the block ChainMail kernel.
    pub block_workgroup: u32,
    /// Elements along z per invocation of the dense per-element passes.
    pub z_run: u32,
    pub brick: u32,
    pub memory_budget_mib: f64,
    /// The Vulkan path commands are recorded for.
    pub api_path: ApiPath,
    /// One line per choice: what was chosen and the device fact behind it.
    pub reasons: Vec<String>,
}

impl DeviceSettings {
    pub fn for_context(ctx: &Context) -> Self {
        Self::choose(ctx.info(), ctx.restricted(), ctx.workgroup(), ctx.block_workgroup(), ctx.z_run())
    }

    pub fn choose(info: &DeviceInfo, restricted: bool, workgroup: [u32; 3], block_workgroup: u32, z_run: u32) -> Self {
        let mib = info.device_local_bytes as f64 / 1048576.0;
        let small = info.device_type == DeviceType::IntegratedGpu
            || (mib > 0.0 && mib < 4096.0 && info.device_type != DeviceType::Cpu);
        let class = if restricted {
            "restricted (forced)"
        } else if info.device_type == DeviceType::DiscreteGpu && !small {
            "discrete"
        } else if info.device_type == DeviceType::Cpu {
            "cpu"
        } else {
            "integrated or embedded"
        };
        let mut reasons = Vec::new();
        let half = restricted || class == "integrated or embedded";
        let inverse_precision = if half { Precision::F16 } else { Precision::F32 };
        reasons.push(match (restricted, half) {
            (true, _) => "inverse grid f16: restricted mode".to_string(),
            (false, true) => {
                format!("inverse grid f16: {} with {mib:.0} MiB device-local, bandwidth-bound", info.device_type)
            }
            (false, false) => "inverse grid f32: enough memory and bandwidth for full precision".to_string(),
        });
        let filterable = half || info.rgba32f_linear_filter;
        let inverse_filter = if filterable { InverseFilter::Hardware } else { InverseFilter::Manual };
        reasons.push(if filterable {
            format!(
                "inverse lookup by the sampler: {} can be linearly filtered",
                if half { "RGBA16F" } else { "RGBA32F" }
            )
        } else {
            "inverse lookup by hand (eight fetches): RGBA32F cannot be linearly filtered here".to_string()
        });
        reasons.push(format!(
            "workgroup {}x{}x{}: {}",
            workgroup[0],
            workgroup[1],
            workgroup[2],
            if restricted {
                "restricted mode's unusual shape".to_string()
            } else {
                format!("subgroup size {}", info.subgroup_size)
            }
        ));
        reasons.push(format!(
            "block ChainMail {block_workgroup} invocations per 8³ block: {}",
            if block_workgroup != crate::vk::block_workgroup_for(info, restricted) {
                "set by --block-workgroup".to_string()
            } else if restricted {
                "restricted mode".to_string()
            } else if info.device_type == DeviceType::Cpu {
                "a CPU device: two of lavapipe's subgroups per block, faster than 64 and, unlike one, \
                 under its loop cap in the worst case (more where a scene's loops need them)"
                    .to_string()
            } else {
                "a GPU".to_string()
            }
        ));
        reasons.push(format!(
            "dense relaxation and global ChainMail passes in runs of {z_run} along z per invocation: {}",
            if z_run != crate::vk::z_run_for(info, restricted) {
                "set by --z-run"
            } else if restricted {
                "restricted mode"
            } else if info.device_type == DeviceType::Cpu {
                "a CPU device: a workgroup's counters and control-block reads cost a loop over the lanes, paid once per run"
            } else {
                "a GPU: one element per invocation, the most invocations"
            }
        ));
        let brick = if !restricted && class == "discrete" { 16 } else { 8 };
        reasons.push(format!(
            "{brick}³ bricks: {}",
            if brick == 16 { "a discrete GPU" } else { "not a discrete GPU (finer residency for smaller memories)" }
        ));
        let quarter = if mib > 0.0 { mib / 4.0 } else { DEFAULT_MEMORY_BUDGET_MIB };
        let memory_budget_mib =
            if restricted { quarter.min(64.0) } else { quarter.min(DEFAULT_MEMORY_BUDGET_MIB) }.max(8.0);
        reasons.push(format!(
            "memory budget {memory_budget_mib:.0} MiB: a quarter of {mib:.0} MiB device-local, at most {}",
            if restricted { 64 } else { 512 }
        ));
        let api_path = ApiPath::for_device(info, restricted);
        reasons.push(format!(
            "{}: {}",
            api_path.describe(),
            match (api_path, restricted) {
                (ApiPath::Vulkan13, _) => "the device has synchronization2 and dynamic rendering".to_string(),
                (ApiPath::Vulkan11, true) => "restricted mode (a Vulkan 1.1 instance)".to_string(),
                (ApiPath::Vulkan11, false) =>
                    format!("the device (Vulkan {}) lacks synchronization2 or dynamic rendering", info.api_version),
            }
        ));
        Self {
            class,
            inverse_precision,
            inverse_filter,
            workgroup,
            block_workgroup,
            z_run,
            brick,
            memory_budget_mib,
            api_path,
            reasons,
        }
    }

    /// Fills what the scene leaves open: precision, brick side, memory budget.
    pub fn apply(&self, scene: &mut Scene) {
        let g = &mut scene.grid;
        g.precision.get_or_insert(self.inverse_precision);
        g.brick.get_or_insert(self.brick);
        g.memory_budget.get_or_insert(self.memory_budget_mib);
    }

    /// Plain-text lines for `vkdeform info`.
    pub fn describe(&self) -> String {
        let mut s = format!("  settings chosen ({}; {}):\n", self.class, self.api_path.describe());
        for r in &self.reasons {
            s += &format!("    {r}\n");
        }
        s
    }
}
