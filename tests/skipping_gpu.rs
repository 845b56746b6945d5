//! Empty-space skipping through the deformation (`occupancy_ranges.comp`, `occupancy_cells.comp`,
//! the leaps in `raycast.comp`, the clipped slices), with numbers:
//! - the twin: the GPU's block ranges and cell classes against `reference::occupancy`;
//! - an invariant independent of the rule: every sample the CPU reference renderer takes in a
//!   cell the GPU called empty has a scalar inside that cell's zero run (deformed and not);
//! - exactness: images with skipping against images without, dense and bricked, after grabs
//!   that pull tissue into air and push air into tissue, both modes; and the samples saved.

mod common;

use glam::{DVec3, UVec3, Vec3};
use vkdeform::engine::Engine;
use vkdeform::reference::occupancy::{self, Cells, ZeroRun};
use vkdeform::reference::{preintegrate, raymarch};
use vkdeform::render::Camera;
use vkdeform::scene::{Interaction, Scene, Storage, TransferFunctionSpec};
use vkdeform::stages::render::{InverseFilter, RenderMode, RenderSettings, RenderStats, PREINT_TABLE, TF_TABLE};
use vkdeform::volume::{phantom, Volume};

const SIZE: u32 = 96;
const SLAB: f32 = 1.0 / 128.0;

fn head() -> Volume {
    phantom::generate("head", UVec3::splat(48), DVec3::ONE).unwrap()
}

/// Tissue pulled out of the head's side into air, then air pushed into its top.
fn grabs() -> Vec<Interaction> {
    vec![
        common::grab([0.84, 0.48, 0.5], [0.1, 0.0, 0.0], false),
        common::grab([0.5, 0.88, 0.5], [0.0, -0.1, 0.0], false),
    ]
}

fn scene(storage: Storage, interactions: Vec<Interaction>) -> Scene {
    let mut s = common::scene([12, 12, 12], interactions, 1000);
    s.materials = vec![];
    s.grid.storage = storage;
    s.transfer_function = TransferFunctionSpec { preset: Some("ct-head".into()), points: None };
    s.render.width = SIZE;
    s.render.height = SIZE;
    s.render.slab = SLAB;
    s.pipeline.relax_steps = 2;
    s
}

fn settings(mode: RenderMode, skip: bool) -> RenderSettings {
    settings_at(mode, skip, SLAB)
}

fn settings_at(mode: RenderMode, skip: bool, slab: f32) -> RenderSettings {
    RenderSettings {
        width: SIZE,
        height: SIZE,
        slab,
        illumination: true,
        mode,
        inverse_filter: InverseFilter::Manual,
        deform: true,
        skip,
    }
}

/// Renders with and without skipping; asserts the images agree to 60 dB. Returns the stats.
fn compare(engine: &mut Engine, mode: RenderMode, label: &str) -> (RenderStats, RenderStats) {
    compare_at(engine, mode, SLAB, label)
}

fn compare_at(engine: &mut Engine, mode: RenderMode, slab: f32, label: &str) -> (RenderStats, RenderStats) {
    let cam = Camera::default();
    let (a, _) = engine.render(&cam, &settings_at(mode, false, slab)).unwrap();
    let off = engine.renderer().last_stats;
    let (b, _) = engine.render(&cam, &settings_at(mode, true, slab)).unwrap();
    let on = engine.renderer().last_stats;
    let p = b.psnr(&a);
    eprintln!(
        "{label} {mode:?} slab {slab}: PSNR {p:.1} dB, largest channel difference {:.2e}, samples {} -> {} ({} skipped), \
         {} of {} cells empty, {} of {} rays stopped early",
        b.max_channel_diff(&a),
        off.samples,
        on.samples,
        on.skipped,
        on.empty_cells,
        on.cells,
        on.terminated,
        on.rays
    );
    assert!(p >= 60.0, "{label} {mode:?}: skipping changed the image, PSNR {p:.1} dB");
    // Per pixel too: lavapipe gave 0 (ray casting) and 4.9e-4 (slices: the clipped triangles'
    // interpolation); a wrongly dropped segment at a surface shows as whole 8-bit levels.
    let worst = b.max_channel_diff(&a);
    assert!(worst <= 1.5 / 255.0, "{label} {mode:?} slab {slab}: a pixel changed by {worst:.2e}");
    assert!(a.coverage() > 0.2, "{label}: the head fills the view ({})", a.coverage());
    (off, on)
}

#[test]
fn skipping_leaves_the_image_unchanged_after_grabs_dense_and_bricked() {
    let ctx = common::gpu();
    for storage in [Storage::Dense, Storage::Bricked] {
        let mut engine = Engine::with_volume(ctx.clone(), scene(storage, grabs()), head(), false).unwrap();
        for state in ["rest", "deformed"] {
            if state == "deformed" {
                let frames = engine.run_scene().unwrap();
                assert!(frames.iter().all(|f| f.chainmail.moved_total > 0), "both grabs moved tissue");
            }
            let label = format!("{storage:?} {state}");
            let (off, on) = compare(&mut engine, RenderMode::Raycast, &label);
            // The ray caster: the same samples but for those leapt over, which are many.
            assert!(on.skipped > 0 && on.leaps > 0, "{label}: nothing was skipped");
            assert!(on.samples * 3 < off.samples * 2, "{label}: {} samples of {}", on.samples, off.samples);
            assert_eq!(on.samples + on.skipped, off.samples + on.leaps, "{label}: every segment is taken or skipped");
            assert_eq!((on.rays, on.terminated), (off.rays, off.terminated), "{label}: the same rays stop");
            let (off, on) = compare(&mut engine, RenderMode::Slices, &label);
            assert!(on.slices <= off.slices && on.samples < off.samples, "{label}: the clip removed fragments");
            // A slab of three voxels: segments reach past the cells' one-voxel halo, so a
            // segment from an empty cell into tissue is not zero (the rule must see both ends).
            for mode in [RenderMode::Raycast, RenderMode::Slices] {
                compare_at(&mut engine, mode, 1.0 / 16.0, &format!("{label} coarse"));
            }
        }
        common::assert_clean(&ctx);
    }
}

/// The GPU's classes against the CPU twin, and the invariant behind them checked by sampling
/// with the reference renderer.
fn check_cells(engine: &Engine, volume: &Volume, deformed: bool, label: &str) -> Vec<u32> {
    let ctx = &engine.ctx;
    let (ranges, classes) = engine.renderer().read_occupancy(ctx).unwrap();
    let cpu_ranges = occupancy::rest_ranges(&volume.data, volume.dims, occupancy::block_side(volume.dims));
    assert_eq!(ranges.len(), cpu_ranges.len());
    for (i, (g, c)) in ranges.iter().zip(&cpu_ranges).enumerate() {
        // The GPU reads the volume from its texture (16-bit normalised): a step of its format.
        let tol = 1e-3 * (c[0].abs() + c[1].abs() + 1.0);
        assert!((g[0] - c[0]).abs() <= tol && (g[1] - c[1]).abs() <= tol, "{label}: block {i}: {g:?} vs {c:?}");
    }
    let tf_table = engine.tf.table(TF_TABLE);
    let runs = occupancy::zero_runs(&tf_table);
    assert!(!runs.is_empty(), "the ct-head TF has transparent air");
    let inverse = engine.read_inverse().unwrap();
    let cells = Cells {
        volume_dims: volume.dims,
        side: occupancy::block_side(volume.dims),
        box_extent: engine.geometry.model_box.extent,
        inverse: deformed.then_some(&inverse),
        tf_domain: engine.tf.domain(),
        runs: &runs,
    };
    let cpu = occupancy::cell_classes(&ranges, &cells);
    let differ = cpu.iter().zip(&classes).filter(|(a, b)| a != b).count();
    eprintln!(
        "{label}: {} of {} cells empty, {differ} differ from the CPU twin",
        classes.iter().filter(|&&k| k > 0).count(),
        classes.len()
    );
    // Portable: a cell whose bound lands within rounding of a voxel or texel border may differ.
    assert!(differ * 200 <= classes.len(), "{label}: {differ} of {} cells differ from the CPU twin", classes.len());
    assert_invariant(engine, volume, deformed.then_some(&inverse), &classes, &runs, label);
    classes
}

/// Every point sampled in a cell of class k has its deformed scalar in run k.
fn assert_invariant(
    engine: &Engine,
    volume: &Volume,
    inverse: Option<&vkdeform::grid::DisplacementField>,
    classes: &[u32],
    runs: &[ZeroRun],
    label: &str,
) {
    let tf_table = engine.tf.table(TF_TABLE);
    let extent = engine.geometry.model_box.extent;
    let s = raymarch::Scene {
        volume: &volume.data,
        volume_dims: volume.dims,
        box_extent: extent,
        inverse,
        tf_domain: engine.tf.domain(),
        tf_table: &tf_table,
        preint: &[],
        preint_n: 0,
        slab: SLAB,
        illumination: false,
    };
    let nb = occupancy::block_dims(volume.dims, occupancy::block_side(volume.dims));
    let cell = extent / volume.dims.as_vec3() * occupancy::block_side(volume.dims) as f32;
    let mut checked = 0;
    for (i, &k) in classes.iter().enumerate() {
        if k == 0 {
            continue;
        }
        let c = UVec3::new(i as u32 % nb.x, (i as u32 / nb.x) % nb.y, i as u32 / (nb.x * nb.y)).as_vec3();
        let r = runs[k as usize - 1];
        for j in 0..125 {
            let f = Vec3::new((j % 5) as f32, ((j / 5) % 5) as f32, (j / 25) as f32) / 4.0;
            let y = ((c + f) * cell).min(extent);
            let v = s.scalar(y);
            assert!(
                v >= r.lo && v <= r.hi,
                "{label}: cell {c} is class {k} but the scalar at {y} is {v}, not in {r:?}"
            );
            checked += 1;
        }
    }
    assert!(checked > 1000, "{label}: only {checked} samples in empty cells");
}

#[test]
fn the_cells_match_the_cpu_twin_and_every_sample_in_an_empty_cell_is_transparent() {
    let ctx = common::gpu();
    let volume = head();
    let mut engine = Engine::with_volume(ctx.clone(), scene(Storage::Dense, grabs()), volume.clone(), false).unwrap();
    let cam = Camera::default();
    engine.render(&cam, &settings(RenderMode::Raycast, true)).unwrap();
    let rest = check_cells(&engine, &volume, true, "rest");
    engine.run_scene().unwrap();
    engine.render(&cam, &settings(RenderMode::Raycast, true)).unwrap();
    let moved = check_cells(&engine, &volume, true, "deformed");
    // The classes followed the deformation: some cells the pulled tissue reached are no longer
    // empty, and some the pushed air reached no longer visible.
    let filled = rest.iter().zip(&moved).filter(|(a, b)| **a > 0 && **b == 0).count();
    let emptied = rest.iter().zip(&moved).filter(|(a, b)| **a == 0 && **b > 0).count();
    eprintln!("after the grabs: {filled} cells filled, {emptied} emptied");
    assert!(filled > 0, "the tissue pulled into air made some empty cells visible");
    assert!(emptied > 0, "the air pushed into the head made some visible cells empty");
    // Skipping with the classes of the rest state would be wrong after the grabs: the
    // invariant fails for them on the deformed volume.
    let inverse = engine.read_inverse().unwrap();
    let runs = occupancy::zero_runs(&engine.tf.table(TF_TABLE));
    let stale = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        assert_invariant(&engine, &volume, Some(&inverse), &rest, &runs, "stale")
    }));
    assert!(stale.is_err(), "the rest state's classes would have hidden tissue after the grabs");
    common::assert_clean(&ctx);
}

#[test]
fn the_cpu_march_with_leaps_is_the_march_without_them() {
    // The reference's own leap, against its march: bit for bit on the CPU, with fewer samples.
    let volume = head();
    let ctx = common::gpu();
    let mut engine = Engine::with_volume(ctx.clone(), scene(Storage::Dense, grabs()), volume.clone(), false).unwrap();
    engine.run_scene().unwrap();
    let tf_table = engine.tf.table(TF_TABLE);
    let preint = preintegrate::table(&tf_table, PREINT_TABLE, SLAB);
    let inverse = engine.read_inverse().unwrap();
    let extent = engine.geometry.model_box.extent;
    let s = raymarch::Scene {
        volume: &volume.data,
        volume_dims: volume.dims,
        box_extent: extent,
        inverse: Some(&inverse),
        tf_domain: engine.tf.domain(),
        tf_table: &tf_table,
        preint: &preint,
        preint_n: PREINT_TABLE,
        slab: SLAB,
        illumination: true,
    };
    let runs = occupancy::zero_runs(&tf_table);
    let ranges = occupancy::rest_ranges(&volume.data, volume.dims, occupancy::block_side(volume.dims));
    let cells = Cells {
        volume_dims: volume.dims,
        side: occupancy::block_side(volume.dims),
        box_extent: extent,
        inverse: Some(&inverse),
        tf_domain: engine.tf.domain(),
        runs: &runs,
    };
    let classes = occupancy::cell_classes(&ranges, &cells);
    let grid = occupancy::CellGrid {
        classes: &classes,
        dims: occupancy::block_dims(volume.dims, occupancy::block_side(volume.dims)),
        size: extent / volume.dims.as_vec3() * occupancy::block_side(volume.dims) as f32,
    };
    let view = Camera::default().view(extent, 64, 64);
    let (mut plain, mut leapt) = (0u64, 0u64);
    for py in 0..64 {
        for px in 0..64 {
            let (o, d) = view.ray(glam::Vec2::new(px as f32 + 0.5, py as f32 + 0.5));
            let (a, na) = occupancy::march(&s, None, o, d);
            let (b, nb) = occupancy::march(&s, Some(&grid), o, d);
            assert_eq!(a, b, "pixel {px} {py}");
            assert_eq!(na.samples + nb.leaps, nb.samples + nb.skipped, "pixel {px} {py}");
            plain += na.samples;
            leapt += nb.samples;
        }
    }
    eprintln!("CPU march: {plain} samples without leaps, {leapt} with");
    assert!(leapt * 3 < plain * 2, "{leapt} of {plain}");
    common::assert_clean(&ctx);
}

#[test]
fn skipping_leaves_the_cranium_ct_unchanged_after_a_drag() {
    let Some(volume) = common::cranium() else { return };
    let ctx = common::gpu();
    // The face pulled out to the side, into the air.
    let drag = Interaction::Drag { from: [48.0, 51.0], to: [60.0, 51.0], hold: false };
    let mut s = scene(Storage::Bricked, vec![drag]);
    s.grid.dims = [24, 24, 24];
    let mut engine = Engine::with_volume(ctx.clone(), s, volume.clone(), false).unwrap();
    for state in ["rest", "deformed"] {
        if state == "deformed" {
            let f = engine.run_scene().unwrap().remove(0);
            assert!(f.pick.as_ref().unwrap().hit && f.chainmail.moved_total > 0, "the drag moved the face");
        }
        let label = format!("Cranium {state}");
        let (off, on) = compare(&mut engine, RenderMode::Raycast, &label);
        assert!(on.samples * 3 < off.samples * 2, "{label}: {} samples of {}", on.samples, off.samples);
        compare(&mut engine, RenderMode::Slices, &label);
        check_cells(&engine, &volume, true, &label);
    }
    common::assert_clean(&ctx);
}
