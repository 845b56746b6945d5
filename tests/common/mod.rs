//! Shared helpers of the GPU tests: a validated context and the validation canary.
#![allow(dead_code)]

pub mod fuzz;
pub mod links;
pub mod sources;

use glam::UVec3;
use vkdeform::grid::{Coefficients, Material, ModelBox, TissueCoefficients};
use vkdeform::scene::{GridSpec, Interaction, PipelineSpec, Scene, VolumeSpec};
use vkdeform::vk::{Context, ContextOptions};

static ONE_GPU_TEST: std::sync::Mutex<()> = std::sync::Mutex::new(());

thread_local! {
    static HOLDS_THE_GPU: std::cell::RefCell<Option<std::sync::MutexGuard<'static, ()>>> =
        const { std::cell::RefCell::new(None) };
}

/// Makes the calling test the only one in this process that uses Vulkan, until its thread ends
/// (the harness runs each test on a thread of its own). The validation layer on Debian 12
/// (1.3.239) reads and changes one global map on every call without a lock
/// (KhronosGroup/Vulkan-ValidationLayers#4391); two tests with contexts open on two threads
/// corrupted the heap once in CI ("tcache_thread_shutdown(): unaligned tcache chunk detected",
/// session_gpu, December 2026). Lavapipe runs each dispatch on every core, so little is lost.
/// Every helper here that makes a context calls it; a test that makes one itself must too.
pub fn one_gpu_test_at_a_time() {
    HOLDS_THE_GPU.with(|held| {
        let mut held = held.borrow_mut();
        if held.is_none() {
            *held = Some(ONE_GPU_TEST.lock().unwrap_or_else(|p| p.into_inner()));
        }
    });
}

/// A context with the validation layer and synchronization validation on. Without a Vulkan
/// device, loader or layer this fails the test with what to install; it never skips.
pub fn gpu() -> Context {
    gpu_with(|_| {})
}

/// [`gpu`] with some options set by `set` (a block workgroup, a run along z, ...).
pub fn gpu_with(set: impl FnOnce(&mut ContextOptions)) -> Context {
    one_gpu_test_at_a_time();
    let mut opts =
        ContextOptions { validation: true, device: std::env::var("VKDEFORM_DEVICE").ok(), ..Default::default() };
    set(&mut opts);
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
/// one of them at random (the GPU stores a one-byte material index per element). 64 is over
/// the 16 that dense relaxation packs per element (`MaterialNeighbours`): these grids take the
/// index path; [`random_coefficients_of`] with 16 or fewer takes the packed one.
pub fn random_coefficients(dims: [u32; 3], seed: u64) -> TissueCoefficients {
    random_coefficients_of(dims, seed, 64)
}

/// [`random_coefficients`] of `count` random materials.
pub fn random_coefficients_of(dims: [u32; 3], seed: u64, count: usize) -> TissueCoefficients {
    let mut s = seed.max(1);
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    };
    let n = UVec3::from_array(dims).element_product() as usize;
    let table: Vec<Coefficients> = (0..count)
        .map(|_| Coefficients { amin: 0.5 + 0.45 * next(), amax: 1.05 + 0.55 * next(), shear: 0.05 + 0.35 * next() })
        .collect();
    let coeff = (0..n).map(|_| table[((next() * count as f32) as usize).min(count - 1)]).collect();
    TissueCoefficients { coeff, material: vec![0; n], fixed: vec![false; n], unmatched: 0 }
}

pub fn unit_box() -> ModelBox {
    ModelBox::unit()
}

/// The brick allocator's invariants on both pools of a bricked engine (no-op on a dense one):
/// see `BrickPool::audit`. Call it after every frame of a session.
pub fn assert_pools_sound(e: &vkdeform::engine::Engine, label: &str) {
    for (name, pool) in [("forward", e.forward.pool()), ("inverse", e.inverse.pool())] {
        if let Some(pool) = pool {
            let broken = pool.audit(&e.ctx).unwrap();
            assert!(broken.is_empty(), "{label}: {name} pool: {}", broken.join("; "));
        }
    }
}

/// Portable bounds for two runs of the same frame (GPU against its CPU twin, dense against
/// bricked, restricted against default). ChainMail's rule uses only add, sub, mul, min and max
/// under NoContraction (`precise`), which Vulkan rounds correctly, so a device that keeps
/// denormals reproduces the CPU bit for bit: lavapipe does (0 h and equal pass counts seen in
/// every test). Relaxation and inversion divide (2.5 ULP in Vulkan) and a device may flush
/// denormals, so a correction within rounding of the eps * h cut may be kept on one device and
/// dropped on another, adding or removing a tail pass of rounding-sized moves. The tests allow
/// that much and no more: PASS_SLACK passes, 1 % + 8 moves, and grids within `TWIN_TOL_H`.
pub const PASS_SLACK: u32 = 2;
/// Largest difference of two runs' grids, in h: 10 ULP of a displacement of 10 h in f32 is
/// 1.2e-5 h; the tail moves above are below eps * h = 1e-6 h by default.
pub const TWIN_TOL_H: f64 = 1e-5;

pub fn assert_passes_close(a: u32, b: u32, what: &str) {
    assert!(a.abs_diff(b) <= PASS_SLACK, "{what}: {a} and {b} passes (allowed to differ by {PASS_SLACK})");
}

/// Counts decided per element against a threshold (links over the tolerance, folded or
/// not-converged elements): a value within rounding of the threshold may fall either side.
pub fn assert_counts_close(a: u32, b: u32, what: &str) {
    assert!(a.abs_diff(b) <= 2 + a.max(b) / 100, "{what}: {a} and {b} (allowed: 1 % + 2)");
}

pub fn assert_moves_close(a: u64, b: u64, what: &str) {
    assert!(a.abs_diff(b) <= 8 + a.max(b) / 100, "{what}: {a} and {b} moves (allowed: 1 % + 8)");
}

/// The Cranium CT (data/cranium.mha), or `None` with a note when it has not been fetched. The
/// data is GPL-2 and fetched, not committed; CI runs scripts/fetch-ct-head.sh first and sets
/// VKDEFORM_REQUIRE_CT=1, so there a test cannot pass without the CT.
#[allow(dead_code)]
pub fn cranium() -> Option<vkdeform::volume::Volume> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/cranium.mha");
    if !path.exists() {
        assert!(
            std::env::var("VKDEFORM_REQUIRE_CT").is_err(),
            "VKDEFORM_REQUIRE_CT is set but data/cranium.mha is absent: run scripts/fetch-ct-head.sh"
        );
        eprintln!("data/cranium.mha is absent (run scripts/fetch-ct-head.sh); this test checks it only when present");
        return None;
    }
    Some(vkdeform::volume::load_file(&path).unwrap())
}
