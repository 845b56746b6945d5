//! Shared helpers of the GPU tests: a validated context and the validation canary.
#![allow(dead_code)]

pub mod fuzz;
pub mod links;
pub mod sources;

use glam::UVec3;
use vkdeform::grid::{Coefficients, Material, ModelBox, TissueCoefficients};
use vkdeform::scene::{GridSpec, Interaction, PipelineSpec, Scene, VolumeSpec};
use vkdeform::vk::{Context, ContextOptions};

/// A context with the validation layer and synchronization validation on. Without a Vulkan
/// device, loader or layer this fails the test with what to install; it never skips.
pub fn gpu() -> Context {
    let opts = ContextOptions { validation: true, device: std::env::var("VKDEFORM_DEVICE").ok(), ..Default::default() };
    match Context::new(&opts) {
        Ok(ctx) => {
            assert!(ctx.validation_enabled());
            ctx
        }
        Err(e) => panic!(
            "GPU tests need a Vulkan device with the Khronos validation layer: {e}\n\
             On Debian/Ubuntu: apt-get install mesa-vulkan-drivers libvulkan1 vulkan-validationlayers vulkan-tools"
        ),
    }
}

/// Fails the test on any validation message.
pub fn assert_clean(ctx: &Context) {
    ctx.wait_idle().unwrap();
    let msgs = ctx.validation_messages();
    assert!(msgs.is_empty(), "{} validation messages:\n{}", msgs.len(), msgs.join("\n"));
}

pub fn grab(at: [f32; 3], mv: [f32; 3], hold: bool) -> Interaction {
    Interaction::grab(at, mv, hold)
}

/// A scene over synthetic coefficients (the volume is not used).
pub fn scene(dims: [u32; 3], interactions: Vec<Interaction>, max_passes: u32) -> Scene {
    Scene {
        volume: VolumeSpec {
            source: "phantom:sphere".into(),
            size: Some([8, 8, 8]),
            spacing: None,
            dims: None,
            voxel_type: None,
            endian: None,
        },
        // f32 inverse grids, so that the suite run restricted (VKDEFORM_RESTRICTED=1) keeps its
        // single-precision bounds; precision_gpu.rs and restricted_gpu.rs test f16.
        grid: GridSpec {
            storage: vkdeform::scene::Storage::Dense,
            precision: Some(vkdeform::scene::Precision::F32),
            ..GridSpec::new(dims)
        },
        materials: vec![Material { name: "all".into(), range: None, amin: 0.8, amax: 1.2, shear: 0.2, fixed: false }],
        interactions,
        // ChainMail only; the relaxation tests switch relaxation on.
        transfer_function: Default::default(),
        camera: Default::default(),
        render: Default::default(),
        pipeline: PipelineSpec {
            max_passes,
            batch: 16,
            relax_steps: 0,
            relax_idle_max_passes: 0,
            ..PipelineSpec::default()
        },
        base_dir: Default::default(),
    }
}

pub fn uniform(dims: [u32; 3], c: Coefficients) -> TissueCoefficients {
    TissueCoefficients::uniform(UVec3::from_array(dims).element_product() as usize, c)
}

/// Random inhomogeneous material from a fixed seed (xorshift): 64 random materials, each element
/// one of them at random (the GPU stores a one-byte material index per element).
pub fn random_coefficients(dims: [u32; 3], seed: u64) -> TissueCoefficients {
    let mut s = seed.max(1);
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    };
    let n = UVec3::from_array(dims).element_product() as usize;
    let table: Vec<Coefficients> = (0..64)
        .map(|_| Coefficients { amin: 0.5 + 0.45 * next(), amax: 1.05 + 0.55 * next(), shear: 0.05 + 0.35 * next() })
        .collect();
    let coeff = (0..n).map(|_| table[((next() * 64.0) as usize).min(63)]).collect();
    TissueCoefficients { coeff, material: vec![0; n], fixed: vec![false; n], unmatched: 0 }
}

pub fn unit_box() -> ModelBox {
    ModelBox::unit()
}
