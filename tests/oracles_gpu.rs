//! Independent oracles (issue 18, item 2): GPU stages against numbers that do not come from the
//! code's own rules. Expected values are worked by hand in the comments or computed here from a
//! closed form; no function of `src/reference` is called. The engine's CPU mirror (which runs
//! `src/reference`) is checked against the same literals where it keeps one (relaxation,
//! inversion).
//!
//! Bounds, not equality: Vulkan guarantees correctly rounded add, sub and mul but only 2.5 ulp
//! for division, and exp / log are looser still, so each check states its bound.
//!
//! Rule mutants, applied to the shader and its CPU twin together so that every twin check
//! passes on them (seen for relax-gibson-rule with `relaxation_rules_match_the_cpu_...`), are
//! killed here: `bash scripts/mutants.sh relax-median-rule relax-gibson-rule tissue-count-rule
//! preintegrate-start-sample invert-lookup-z-shrunk`. The mutations noted at each test were
//! also seen to fail in the shader alone.

mod common;

use glam::{DMat3, DVec3, UVec3, Vec3};
use vkdeform::engine::Engine;
use vkdeform::grid::field::{FIXED_BIT, PINNED_BIT};
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, Material, ModelBox, Region, TissueCoefficients};
use vkdeform::reference::relax::RelaxRule;
use vkdeform::scene::{Scene, Storage, TransferFunctionSpec};
use vkdeform::stages::render::PREINT_TABLE;
use vkdeform::volume::Volume;

// ---------------------------------------------------------------------------------------------
// 1. Relaxation, worked by hand.
// ---------------------------------------------------------------------------------------------

/// Largest relaxation error allowed, in model units. Every hand-worked value below is a dyadic
/// fraction of h (exact in f32) except Gibson's means over 3, 5 and 6 neighbours, whose one
/// division is within 2.5 ulp (~1e-7 at these magnitudes).
const RELAX_TOL: f32 = 1e-6;

/// Runs `passes` relaxation passes over `field` with the GPU and the CPU mirror and checks
/// both against `expected` (displacements in units of h, one per element), on a dense grid
/// (relax.comp) and on a bricked one of 8³ bricks (relax_block.comp's red-black tiles), and
/// that every pass processed the whole grid (mutant `relax-pairs-last-pair`: the dense pass
/// counting two elements for a row's last pair of one, in the 3-wide bent block), or with
/// `deformed` the region that relaxation starts from (that region grown by one), pass for pass.
fn check_relaxation(
    label: &str,
    field: &DisplacementField,
    tissue: &TissueCoefficients,
    (rule, constrained): (RelaxRule, bool),
    passes: u32,
    expected: &[Vec3],
    deformed: Option<Region>,
) {
    let ctx = common::gpu();
    let (dims, extent) = (field.geometry.dims.to_array(), field.geometry.model_box.extent);
    for storage in [Storage::Dense, Storage::Bricked] {
        let label = format!("{label}, {storage:?}");
        let mut scene = common::scene(dims, vec![], 10);
        scene.pipeline.relax_rule = rule;
        scene.pipeline.relax_constrained = constrained;
        // Gibson's band of 1/8 h: dyadic, so the hand arithmetic stays exact.
        scene.pipeline.relax_band = 0.125;
        scene.pipeline.relax_idle_max_passes = passes;
        scene.grid.storage = storage;
        if storage == Storage::Bricked {
            scene.grid.brick = Some(8);
        }
        let mut tissue = tissue.clone();
        tissue.fixed = (0..field.texels.len()).map(|i| field.flags(i) & FIXED_BIT != 0).collect();
        let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox { extent }, tissue, true).unwrap();
        assert_eq!(engine.forward.is_bricked(), storage == Storage::Bricked, "{label}");
        engine.set_forward(field).unwrap();
        // Every pass covers the whole grid (set_forward marks it deformed), or the given
        // region grown by one: the elements processed, both colours of a red-black pass, are
        // the region's, pass for pass.
        let mut region_elements = field.texels.len() as u64;
        if let Some(r) = deformed {
            engine.set_deformed_region(r).unwrap();
            region_elements = r.grown(field.geometry.dims).extent().as_u64vec3().element_product();
        }
        let f = engine.relax_and_invert(passes).unwrap();
        assert_eq!(f.relax.passes, passes, "{label}: passes run");
        assert_eq!(f.relax_processed, passes as u64 * region_elements, "{label}: elements processed");
        let h = field.geometry.spacing().x;
        let gpu = engine.read_forward().unwrap();
        for (who, got) in [("GPU", &gpu), ("CPU", engine.cpu_field().unwrap())] {
            for (i, want) in expected.iter().enumerate() {
                let (d, e) = (got.displacement(i), *want * h);
                assert!(
                    (d - e).abs().max_element() <= RELAX_TOL,
                    "{label} {who}: element {} is {} h, expected {} h",
                    field.geometry.coord(i),
                    d / h,
                    *want
                );
            }
        }
    }
    common::assert_clean(&ctx);
}

/// Chain of 8 elements along x, h = 1/8 on every axis. Element 0 is fixed at d = (0, -1/4, 0) h,
/// element 7 pinned at d = (1, 1/4, 0) h, the rest at rest. Red-black: passes 0 and 2 relax the
/// even elements, 1 and 3 the odd ones (element 0 is even: were it not held, pass 0 would move
/// its y to its neighbour's 0). Values in units of h.
///
/// Median (two neighbours: their mean; one neighbour: its value; pin and fixed end stay), x:
///   pass 0: q6 = (0 + 1)/2 = 1/2          pass 1: q5 = (0 + 1/2)/2 = 1/4
///   pass 2: q4 = (0 + 1/4)/2 = 1/8, q6 = (1/4 + 1)/2 = 5/8
///   pass 3: q3 = (0 + 1/8)/2 = 1/16, q5 = (1/8 + 5/8)/2 = 3/8
/// y: pass 0: q6 = 1/8; pass 1: q1 = -1/8, q5 = 1/16; pass 2: q2 = -1/16, q4 = 1/32, q6 = 5/32;
/// pass 3: q1 = (-1/4 - 1/16)/2 = -5/32, q3 = -1/64, q5 = 3/32.
/// Constrained (amin 3/4, amax 5/4, shear 1/4: every link allows |d_e - d_n| <= h/4 per
/// component), element 6's x box is
/// [q7 - 1/4, q5 + 1/4] = [3/4, 1/4]: empty (link 6-7 broken on entry), so its x stays and no
/// x moves anywhere; y boxes are never empty and a midpoint lies in them, so y is as unconstrained.
///
/// Gibson (band b = 1/8: fix = clamp(q_e - q_n, -b, b) - (q_e - q_n), move by the mean fix), x:
///   pass 0: q6 = 0 + (0 + (-1/8 + 1))/2 = 7/16
///   pass 1: q5 = 0 + (0 + (-1/8 + 7/16))/2 = 5/32
///   pass 2: q6 = 7/16 + ((1/8 - 9/32) + (-1/8 + 9/16))/2 = 37/64; q4 = (0 + (-1/8 + 5/32))/2 = 1/64
///   pass 3: q5 = 5/32 + ((1/8 - 9/64) + (-1/8 + 27/64))/2 = 19/64; q3: offset -1/64 inside the band
/// y: pass 0: q6 = (-1/8 + 1/4)/2 = 1/16; pass 1: q1 = (1/8 - 1/4)/2 = -1/16; pass 2:
/// q6 = 1/16 + (-1/8 + 3/16)/2 = 3/32; pass 3: q1 = -1/16 + (1/8 - 3/16)/2 = -3/32; elements 2
/// and 5 see offsets inside the band (nothing pulls). Constrained: x as for the median (empty
/// box), y inside its boxes.
///
/// Mutation seen to fail: relax_rule.glsl `middle_two`, mean of the middle two `* 0.5` -> `* 0.25`:
/// "chain, Median, constrained=false GPU: element [1, 0, 0] is [0, -0.06640625, 0] h, expected
/// [0, -0.15625, 0] h"; Gibson `sum / float(n)` -> `sum / float(n + 1)`: "chain, Gibson,
/// constrained=false GPU: element [1, 0, 0] is [0, -0.06944445, 0] h, expected [0, -0.09375, 0]
/// h"; an empty box taking its lower bound, `nd[c] = d[c]` -> `nd[c] = lo[c]`: "chain, Median,
/// constrained=true GPU: element [3, 0, 0] is [0.125, -0.015625, 0] h, expected [0, -0.015625, 0]
/// h"; fixed tissue not held, `HELD_BITS` -> `PINNED_BIT`: "element [0, 0, 0] is [0, 0, 0] h,
/// expected [0, -0.25, 0] h".
/// Measured on lavapipe: GPU and CPU within RELAX_TOL of every literal.
#[test]
fn a_relaxed_chain_matches_the_hand_worked_passes() {
    relaxed_chain(0);
}

/// The same chain shifted 4 elements along x behind a fixed run (elements 0 to 4 fixed at
/// element 0's displacement, element 4 being the chain's first), so that it crosses the face
/// between two 8³ bricks (and two of relax_block.comp's tiles) at x = 8: elements 0 to 3 are
/// held and only the fixed element 4 reads them, so the chain's values are the ones above, and
/// x + 4 keeps each element's colour.
///
/// Mutation seen to fail (`bash scripts/mutants.sh relax-tiles-halo-not-loaded`): the tiles'
/// face halo not loaded: "chain at x + 4, Median, constrained=false, Bricked GPU: element
/// [7, 0, 0] is [0, -0.0625, 0] h, expected [0.0625, -0.015625, 0] h". The tiles relaxing the
/// even elements in every pass (`relax-tiles-sweep-colour`) fail the chain at x + 0 (its
/// bricked run settles before its 4 passes: "passes run").
#[test]
fn a_relaxed_chain_across_a_brick_face_matches_the_hand_worked_passes() {
    relaxed_chain(4);
}

/// The chain at x + 4 again, with relaxation over the region from x = 3 (a grab's region grown
/// by one starts wherever the grab was; the other chains' regions start at x = 0): the pairs of
/// relax.comp then begin at an odd x, (3, 4), (5, 6), ..., and the element of a pass's colour
/// is the pair's first in one pass and its second in the next. Only elements 3 and up are
/// processed, 9 a pass; elements 0 to 4 are held, so the values are the chain's above.
///
/// Mutation seen to fail (`bash scripts/mutants.sh relax-pairs-colour-relative`): the pairs'
/// colour taken from x relative to the region's start, so every pass relaxes the other colour:
/// "chain at x + 4 from x = 3, Median, constrained=false, Dense GPU: element [6, 0, 0] is
/// [0, -0.09375, 0] h, expected [0, -0.0625, 0] h".
#[test]
fn a_relaxed_chain_whose_region_starts_at_an_odd_x_matches_the_hand_worked_passes() {
    relaxed_chain_over(4, Some(Region { min: UVec3::new(4, 0, 0), max: UVec3::new(12, 1, 1) }));
}

/// The chain above, starting at x = `at` behind `at` fixed elements.
fn relaxed_chain(at: usize) {
    relaxed_chain_over(at, None)
}

/// [`relaxed_chain`], relaxed from `deformed` (see `check_relaxation`) when given.
fn relaxed_chain_over(at: usize, deformed: Option<Region>) {
    let dims = [8 + at as u32, 1, 1];
    let h = 0.125;
    let geometry =
        GridGeometry::new(UVec3::from_array(dims), ModelBox { extent: Vec3::new(h * dims[0] as f32, 0.125, 0.125) })
            .unwrap();
    let mut field = DisplacementField::at_rest(geometry);
    for i in 0..=at {
        field.set_displacement(i, Vec3::new(0.0, -0.25, 0.0) * h);
        field.set_flags(i, FIXED_BIT);
    }
    field.set_displacement(at + 7, Vec3::new(1.0, 0.25, 0.0) * h);
    field.set_flags(at + 7, PINNED_BIT);
    let chain = |x: [f32; 8], y: [f32; 8]| -> Vec<Vec3> {
        let held = std::iter::repeat(Vec3::new(0.0, -0.25, 0.0)).take(at);
        held.chain((0..8).map(|i| Vec3::new(x[i], y[i], 0.0))).collect()
    };
    let median = [0.0, 0.0, 0.0, 0.0625, 0.125, 0.375, 0.625, 1.0];
    let median_y = [-0.25, -0.15625, -0.0625, -0.015625, 0.03125, 0.09375, 0.15625, 0.25];
    let only_pin = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    let gibson = [0.0, 0.0, 0.0, 0.0, 1.0 / 64.0, 19.0 / 64.0, 37.0 / 64.0, 1.0];
    let gibson_y = [-0.25, -3.0 / 32.0, 0.0, 0.0, 0.0, 0.0, 3.0 / 32.0, 0.25];
    let links = Coefficients { amin: 0.75, amax: 1.25, shear: 0.25 };
    for (rule, constrained, expected) in [
        (RelaxRule::Median, false, chain(median, median_y)),
        (RelaxRule::Median, true, chain(only_pin, median_y)),
        (RelaxRule::Gibson, false, chain(gibson, gibson_y)),
        (RelaxRule::Gibson, true, chain(only_pin, gibson_y)),
    ] {
        let from = deformed.map(|r| format!(" from x = {}", r.grown(geometry.dims).min.x)).unwrap_or_default();
        let label = format!("chain at x + {at}{from}, {rule:?}, constrained={constrained}");
        let tissue = common::uniform(dims, links);
        check_relaxation(&label, &field, &tissue, (rule, constrained), 4, &expected, deformed);
    }
}

/// Two materials in a chain of 4 along x, h = 1/8: elements 0 and 1 of material A (shear 1/4),
/// 2 and 3 of B (shear 3/4), amin 3/4 and amax 5/4 for both. A link's coefficients are the
/// mean of its ends' (link 1-2: shear 1/2). Element 0 is fixed at rest, element 3 pinned at
/// y = 5/4 h, the others at rest; only y moves (x and z stay 0: their medians and boxes hold 0).
/// Median, constrained, red-black (pass 0 and 2 the even elements, 1 and 3 the odd), y in h:
///   pass 0: q2 median (0 + 5/4)/2 = 5/8, box [0 - 1/2, 0 + 1/2] (link 1-2) and
///           [5/4 - 3/4, 5/4 + 3/4] (link 2-3) = [1/2, 1/2] -> 1/2
///   pass 1: q1 median (0 + 1/2)/2 = 1/4, box [-1/4, 1/4] and [0, 1] -> 1/4
///   pass 2: q2 median (1/4 + 5/4)/2 = 3/4, box [-1/4, 3/4] and [1/2, 2] -> 3/4
///   pass 3: q1 median (0 + 3/4)/2 = 3/8, box [-1/4, 1/4] and [1/4, 5/4] -> 1/4 (stays)
/// Every pass reads a neighbour of the other material, so an element that took its own
/// coefficients for the link 1-2 (shear 3/4 from element 2, 1/4 from element 1) would differ in
/// pass 0 already: q2 = 5/8 (mutant `relax-mixed-links-own-coefficients`).
#[test]
fn a_relaxed_chain_of_two_materials_matches_the_hand_worked_passes() {
    let dims = [4, 1, 1];
    let h = 0.125;
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox { extent: Vec3::new(0.5, h, h) }).unwrap();
    let mut field = DisplacementField::at_rest(geometry);
    field.set_flags(0, FIXED_BIT);
    field.set_displacement(3, Vec3::new(0.0, 1.25, 0.0) * h);
    field.set_flags(3, PINNED_BIT);
    let a = Coefficients { amin: 0.75, amax: 1.25, shear: 0.25 };
    let b = Coefficients { shear: 0.75, ..a };
    let mut tissue = common::uniform(dims, a);
    tissue.coeff[2] = b;
    tissue.coeff[3] = b;
    let expected: Vec<Vec3> = [0.0, 0.25, 0.75, 1.25].iter().map(|&y| Vec3::new(0.0, y, 0.0)).collect();
    check_relaxation("chain of two materials", &field, &tissue, (RelaxRule::Median, true), 4, &expected, None);
}

/// Expected x displacement (units of h) of each element of a 3x3x3 block from its class:
/// [corner, outer edge, outer face centre, middle-layer edge, middle-layer face centre, centre],
/// where the middle layer is y = 1 and the class counts the coordinates equal to 1.
fn block(classes: [f64; 6]) -> Vec<Vec3> {
    let g = GridGeometry::new(UVec3::splat(3), ModelBox { extent: Vec3::splat(0.75) }).unwrap();
    (0..27)
        .map(|i| {
            let e = g.coord(i);
            let ones = (e.x == 1) as usize + (e.y == 1) as usize + (e.z == 1) as usize;
            let class = if e.y == 1 { 2 + ones } else { ones };
            Vec3::new(classes[class] as f32, 0.0, 0.0)
        })
        .collect()
}

/// A 3x3x3 block, h = 1/4, nothing pinned: x displacement 1 h in the layers y = 0 and y = 2 and
/// 0 in y = 1 (a bent slab). Colours: corners and face centres even (relaxed in pass 0), edges
/// and centre odd (pass 1). Only x is nonzero; y and z stay 0. Values in units of h.
///
/// Median, unconstrained, 4 passes. Pass 0: every even element's median is its own value
/// (corner [1, 1, 0] -> 1; middle face [0, 1, 1, 0, 0] -> 0; outer face [1, 1, 1, 1, 0] -> 1).
/// Pass 1: middle edges [0, 0, 1, 1] -> 1/2, outer edges [0, 1, 1, 1] -> 1, centre
/// [0, 0, 0, 0, 1, 1] -> 0. Pass 2: middle faces [0, 1/2, 1/2, 1, 1] -> 1/2, the rest stay. Pass 3:
/// centre [1/2 x4, 1, 1] -> 1/2, middle edges [1/2, 1/2, 1, 1] -> 3/4.
///
/// Constrained (amin 1/2, amax 3/2: on-axis |q_e - q_n| <= 1/2; shear 3/4 laterally), 2 passes.
/// Pass 0: corner box [1 - 1/2, 0 + 3/4] = [1/2, 3/4], median 1 -> 3/4; outer face, same box ->
/// 3/4; middle face box [1 - 3/4, 0 + 1/2] = [1/4, 1/2], median 0 -> 1/4. Pass 1: centre box
/// [0, 3/4], median of [1/4 x4, 3/4 x2] = 1/4; middle edge box [0, 3/4], median of
/// [1/4, 1/4, 3/4, 3/4] = 1/2; outer edge box [1/4, 1], median of [1/4, 3/4 x3] = 3/4.
///
/// Gibson (band 1/8), unconstrained, 2 passes. Pass 0: corner 1 + (-7/8)/3 = 17/24; outer face
/// 1 + (-7/8)/5 = 33/40; middle face 0 + (7/8 + 7/8)/5 = 7/20. Pass 1: centre
/// (4 (-1/8 + 7/20) + 2 (-1/8 + 33/40))/6 = 23/60; middle edge (2 (9/40) + 2 (17/24 - 1/8))/4 =
/// 97/240; outer edge 1 + (2 (1/8 - 7/24) + (1/8 - 13/20) + (1/8 - 7/40))/4 = 371/480.
/// Constrained (as above): pass 0 clamps the outer face 33/40 into [1/2, 3/4] -> 3/4 (corner
/// 17/24 and middle face 7/20 lie inside their boxes); pass 1: centre (4 (9/40) + 2 (5/8))/6 =
/// 43/120, outer edge 1 + (-1/3 - 21/40 - 1/8)/4 = 181/240, middle edge unchanged 97/240; all
/// inside their boxes.
///
/// Mutation seen to fail: relax.comp Gibson `sum / float(n)` -> `sum / float(n + 1)`: "block,
/// Gibson, constrained=false GPU: element [0, 0, 0] is [0.78125, 0, 0] h, expected [0.7083333, 0,
/// 0] h" (1 - 7/8 / 4); the median `* 0.5` -> `* 0.25`: "block, Median, constrained=false GPU:
/// element [0, 0, 0] is [0.5, 0, 0] h, expected [1, 0, 0] h".
#[test]
fn a_relaxed_bent_block_matches_the_hand_worked_passes() {
    let dims = [3, 3, 3];
    let extent = Vec3::splat(0.75);
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox { extent }).unwrap();
    let mut field = DisplacementField::at_rest(geometry);
    for i in 0..27 {
        if geometry.coord(i).y != 1 {
            field.set_displacement(i, Vec3::new(0.25, 0.0, 0.0));
        }
    }
    let links = Coefficients { amin: 0.5, amax: 1.5, shear: 0.75 };
    for (rule, constrained, passes, expected) in [
        (RelaxRule::Median, false, 4, block([1.0, 1.0, 1.0, 0.75, 0.5, 0.5])),
        (RelaxRule::Median, true, 2, block([0.75, 0.75, 0.75, 0.5, 0.25, 0.25])),
        (RelaxRule::Gibson, false, 2, block([17.0 / 24.0, 371.0 / 480.0, 0.825, 97.0 / 240.0, 0.35, 23.0 / 60.0])),
        (RelaxRule::Gibson, true, 2, block([17.0 / 24.0, 181.0 / 240.0, 0.75, 97.0 / 240.0, 0.35, 43.0 / 120.0])),
    ] {
        let label = format!("block, {rule:?}, constrained={constrained}");
        let tissue = common::uniform(dims, links);
        check_relaxation(&label, &field, &tissue, (rule, constrained), passes, &expected, None);
    }
}

// ---------------------------------------------------------------------------------------------
// 2. Tissue coefficients of an analytic step volume.
// ---------------------------------------------------------------------------------------------

/// A 16 x 8 x 2 volume with a staircase step: voxel (x, y, z) is -1000 where x < 4 + y and +100
/// elsewhere. On a 4 x 8 x 1 grid each cell averages 4 x 1 x 2 voxels; cell (gx, gy) holds
/// k = clamp(4 + gy - 4 gx, 0, 4) voxels of each row below the step, so its mean is
/// (-1000 k + 100 (4 - k)) / 4 = 100 - 275 k: 100, -175, -450, -725 or -1000, all five present
/// (gx = 1 and 2 straddle the step by 1/4, 1/2, 3/4). Five materials 2 HU wide around those
/// means (the -1000 one fixed) and a sixth that nothing matches: a mean off by more than 1 HU
/// lands on the sixth (the no-match fallback) and shows as unmatched.
///
/// Mutation seen to fail: tissue.comp `count` + 1.0 -> "cell [0, 0, 0]: material (mean -1000
/// expected) left: 5 right: 4"; `cell_range` lo + 1 (each cell one voxel short on the left) ->
/// "cell [1, 1, 0]: material (mean -175 expected) left: 5 right: 1".
#[test]
fn tissue_of_a_step_volume_is_the_box_filter_mean_in_closed_form() {
    let ctx = common::gpu();
    let (vol, grid) = (UVec3::new(16, 8, 2), [4, 8, 1]);
    let data = (0..vol.element_product()).map(|i| if i % 16 < 4 + (i / 16) % 8 { -1000.0 } else { 100.0 }).collect();
    let volume = Volume::new(vol, DVec3::ONE, data, "step").unwrap();
    let material = |k: u32| {
        let mean = 100.0 - 275.0 * k as f32;
        let c = 0.1 * k as f32;
        Material {
            name: format!("k{k}"),
            range: Some([mean - 1.0, mean + 1.0]),
            amin: 0.5 + c,
            amax: 1.5 + c,
            shear: 0.2 + c,
            fixed: k == 4,
        }
    };
    let mut materials: Vec<Material> = (0..5).map(material).collect();
    materials.push(Material { range: Some([5000.0, 5001.0]), ..material(5) });
    let mut scene = common::scene(grid, vec![], 10);
    scene.materials = materials.clone();
    let engine = Engine::with_volume(ctx.clone(), scene, volume, false).unwrap();
    let gpu = engine.read_tissue().unwrap();
    let rest = engine.read_forward().unwrap();
    let g = engine.geometry;
    for i in 0..g.len() {
        let e = g.coord(i);
        let k = (4 + e.y as i32 - 4 * e.x as i32).clamp(0, 4) as usize;
        assert_eq!(gpu.material[i] as usize, k, "cell {e}: material (mean {} expected)", 100 - 275 * k as i32);
        assert_eq!(gpu.coeff[i], materials[k].coefficients(), "cell {e}");
        assert_eq!(gpu.fixed[i], k == 4, "cell {e}: fixed");
        assert_eq!(rest.flags(i) & FIXED_BIT != 0, k == 4, "cell {e}: FIXED flag of the rest grid");
    }
    assert_eq!(engine.tissue.unmatched, Some(0));
    common::assert_clean(&ctx);
}

// ---------------------------------------------------------------------------------------------
// 3. The pre-integration table in closed form.
// ---------------------------------------------------------------------------------------------

/// Opacity in the TF is per this length (vkdeform's OPACITY_UNIT_LENGTH, 1/256 model units).
const UNIT: f64 = 1.0 / 256.0;

/// The GPU table for a TF of `[value, r, g, b, alpha]` rows over [0, 1] and a slab of `slab`.
fn gpu_table(rows: Vec<[f32; 5]>, slab: f64) -> Vec<[f32; 4]> {
    let ctx = common::gpu();
    let mut scene: Scene = common::scene([2, 2, 2], vec![], 10);
    scene.transfer_function = TransferFunctionSpec { preset: None, points: Some(rows) };
    let coeff = common::uniform([2, 2, 2], Coefficients { amin: 0.8, amax: 1.2, shear: 0.2 });
    let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, false).unwrap();
    engine.prepare_render(slab as f32).unwrap();
    let table = engine.renderer().read_table(&ctx).unwrap();
    common::assert_clean(&ctx);
    table
}

/// Largest difference between the table and `exact(front, back)` (normalised scalars of entry
/// (i, j), stored at j * n + i), over all entries and channels.
fn table_error(table: &[[f32; 4]], exact: impl Fn(f64, f64) -> [f64; 4]) -> f64 {
    let n = PREINT_TABLE;
    let mut worst = 0.0f64;
    for j in 0..n {
        for i in 0..n {
            let want = exact(i as f64 / (n - 1) as f64, j as f64 / (n - 1) as f64);
            for c in 0..4 {
                worst = worst.max((table[j * n + i][c] as f64 - want[c]).abs());
            }
        }
    }
    worst
}

/// An entry is the slab integral of the TF's colour c(s) against extinction
/// tau(s) = -ln(1 - alpha(s)) / UNIT, the scalar running linearly from front to back over the
/// slab length D: opacity 1 - exp(-int tau), colour int c tau exp(-int_0^t tau) dt (associated).
///
/// Constant TF (rgb, alpha): opacity 1 - (1 - alpha)^(D / UNIT), colour rgb * opacity. The
/// table's 32 steps compose exactly for a constant, so the bound is rounding: exp and log on
/// the GPU are within a few ulp, 32 products of transmittance add ~32 ulp: 2e-5.
///
/// Alpha linear in the scalar, colour constant: g = 1 - alpha runs linearly from g_f to g_b,
/// and the mean of -ln g over the slab is (G(g_f) - G(g_b)) / (g_b - g_f) with
/// G(g) = g ln g - g (-ln g_f when g_b = g_f), so int tau = D / UNIT times that; colour is rgb
/// times the opacity. 32 midpoint steps of f = -ln g err by at most max|f''| / (24 * 32^2) =
/// (0.5 / 0.4)^2 / 24576 = 6.4e-5 in the mean, times D / UNIT = 2 in the exponent: bound
/// 1.3e-4 + 2e-5 rounding.
///
/// Colour linear, alpha constant (tau constant, E = exp(-tau D)): colour
/// c_f (1 - E) + (c_b - c_f) ((1 - E) / (tau D) - E), opacity 1 - E. The steps weight each
/// sub-slab's colour at its midpoint; the error is about |c_b - c_f| tau D (1 - E) / (12 * 32^2)
/// = 8.5e-5 for |c_b - c_f| <= 1 at D = 2 UNIT: bound 1e-4 + 2e-5 rounding.
///
/// Measured on lavapipe: constant 1.07e-6, linear alpha 2.36e-5, linear colour 8.51e-5 (the
/// predicted midpoint error, 8.5e-5, is what remains).
///
/// Mutation seen to fail: preintegrate.comp sampling each step at its start, `(float(k) + 0.5)`
/// -> `float(k)`: "linear alpha: 0.01025211729799913"; colour not associated, `c += w * v.rgb` ->
/// `c += alpha * v.rgb`: "constant TF: 0.35579730148315425". Not seen: the 0.9999 alpha clamp
/// (-> 0.999 passes; no TF here comes near opaque).
#[test]
fn the_pre_integration_table_has_the_closed_forms_of_constant_and_linear_tfs() {
    // Constant: alpha 0.3 over three unit lengths: 1 - 0.7^3 = 0.657.
    let slab = 3.0 * UNIT;
    let table = gpu_table(vec![[0.0, 0.9, 0.6, 0.3, 0.3], [1.0, 0.9, 0.6, 0.3, 0.3]], slab);
    let a = 1.0 - 0.7f64.powi(3);
    let err = table_error(&table, |_, _| [0.9 * a, 0.6 * a, 0.3 * a, a]);
    eprintln!("constant TF: largest error {err:.2e}");
    assert!(err <= 2e-5, "constant TF: {err}");

    // Alpha from 0.1 to 0.6, colour (0.2, 0.4, 0.8).
    let slab = 2.0 * UNIT;
    let table = gpu_table(vec![[0.0, 0.2, 0.4, 0.8, 0.1], [1.0, 0.2, 0.4, 0.8, 0.6]], slab);
    let err = table_error(&table, |sf, sb| {
        let (gf, gb) = (1.0 - (0.1 + 0.5 * sf), 1.0 - (0.1 + 0.5 * sb));
        let big_g = |g: f64| g * g.ln() - g;
        let mean_ext = if (gb - gf).abs() < 1e-9 { -gf.ln() } else { -(big_g(gb) - big_g(gf)) / (gb - gf) };
        let a = 1.0 - (-(slab / UNIT) * mean_ext).exp();
        [0.2 * a, 0.4 * a, 0.8 * a, a]
    });
    eprintln!("linear alpha: largest error {err:.2e}");
    assert!(err <= 1.5e-4, "linear alpha: {err}");

    // Colour (s, 1 - s, 0.5), alpha 0.5.
    let table = gpu_table(vec![[0.0, 0.0, 1.0, 0.5, 0.5], [1.0, 1.0, 0.0, 0.5, 0.5]], slab);
    let tau_d = -(0.5f64).ln() * slab / UNIT;
    let e = (-tau_d).exp();
    let err = table_error(&table, |sf, sb| {
        let colour = |cf: f64, cb: f64| cf * (1.0 - e) + (cb - cf) * ((1.0 - e) / tau_d - e);
        [colour(sf, sb), colour(1.0 - sf, 1.0 - sb), colour(0.5, 0.5), 1.0 - e]
    });
    eprintln!("linear colour: largest error {err:.2e}");
    assert!(err <= 1.2e-4, "linear colour: {err}");
}

// ---------------------------------------------------------------------------------------------
// 4. Inversion of analytic maps against their exact inverses.
// ---------------------------------------------------------------------------------------------

/// An analytic forward map: its displacement d(x) and its exact inverse y -> x with x + d(x) = y.
struct Map {
    name: &'static str,
    displacement: Box<dyn Fn(DVec3) -> DVec3>,
    inverse: Box<dyn Fn(DVec3) -> DVec3>,
    /// Largest error allowed, in units of the smallest h.
    bound_h: f64,
}

/// Trilinear interpolation of `field`'s displacements (samples at the cell centres) at `x`,
/// in f64: the map the grid represents, written out here.
fn interpolate(field: &DisplacementField, x: DVec3) -> DVec3 {
    let g = field.geometry;
    let q = x / g.spacing().as_dvec3() - 0.5;
    let top = (g.dims - 2).as_dvec3();
    let base = q.floor().clamp(DVec3::ZERO, top);
    let f = (q - base).clamp(DVec3::ZERO, DVec3::ONE);
    let mut d = DVec3::ZERO;
    for corner in 0..8u32 {
        let o = UVec3::new(corner & 1, (corner >> 1) & 1, corner >> 2);
        let w = DVec3::select(o.as_dvec3().cmpeq(DVec3::ONE), f, DVec3::ONE - f);
        d += w.element_product() * field.displacement(g.index(base.as_uvec3() + o)).as_dvec3();
    }
    d
}

/// Inverts `map` sampled on a `dims` grid over the unit box (GPU, and the CPU mirror). Returns
/// for each, in h, the largest error against the map's exact inverse and against the exact
/// inverse of the sampled, interpolated map (x = y - interpolate(x), iterated to convergence:
/// every map here has |grad d| < 1/2), over the inverse elements whose exact preimage lies inside
/// the forward grid's texel-centre hull (outside it the grid clamps), and how many there were.
fn inversion_error(map: &Map, dims: [u32; 3]) -> [(f64, f64, usize); 2] {
    let ctx = common::gpu();
    let coeff = common::uniform(dims, Coefficients { amin: 0.5, amax: 2.0, shear: 1.0 });
    let scene = common::scene(dims, vec![], 10);
    let tol = scene.pipeline.invert_tol;
    let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, true).unwrap();
    let g = engine.geometry;
    let mut field = DisplacementField::at_rest(g);
    for i in 0..g.len() {
        let x = g.rest_position(g.coord(i)).as_dvec3();
        field.set_displacement(i, (map.displacement)(x).as_vec3());
    }
    engine.set_forward(&field).unwrap();
    engine.relax_and_invert(0).unwrap();
    let h = g.spacing().as_dvec3();
    let (lo, hi) = (h * 0.5, DVec3::ONE - h * 0.5);
    let gpu = engine.read_inverse().unwrap();
    let out = [&gpu, engine.cpu_inverse().unwrap()].map(|inv| {
        let ig = inv.geometry;
        let (mut worst, mut worst_interp, mut n) = (0.0f64, 0.0f64, 0);
        for i in 0..ig.len() {
            let y = ig.rest_position(ig.coord(i)).as_dvec3();
            let x = (map.inverse)(y);
            if x.cmplt(lo).any() || x.cmpgt(hi).any() {
                continue;
            }
            n += 1;
            assert!(inv.texels[i][3] <= tol, "{}: element {} not converged", map.name, ig.coord(i));
            let mut xi = x;
            for _ in 0..100 {
                xi = y - interpolate(&field, xi);
            }
            let got = y + inv.displacement(i).as_dvec3();
            worst = worst.max((got - x).abs().max_element() / h.min_element());
            worst_interp = worst_interp.max((got - xi).abs().max_element() / h.min_element());
        }
        (worst, worst_interp, n)
    });
    common::assert_clean(&ctx);
    out
}

/// Translation, shear and rotation are linear: trilinear interpolation reproduces them, so the
/// error is the solver's residual tolerance (1e-5 h) over the smallest singular value of the
/// map (1, 1 and 0.86 for the shear k = 0.3) plus f32 rounding of the stored map (~1e-6 h):
/// bound 5e-5 h.
///
/// Gaussian bump d = (a exp(-|x - c|^2 / s^2), 0, 0), a = 0.03, s = 0.25, exact inverse by
/// Newton in f64 (y and z of the preimage are those of the target). The grid interpolates the
/// sampled bump: |d_interp - d| <= sum_a h_a^2 / 8 * max|d_aa| with max|d_aa| = 2 a / s^2, i.e.
/// 1.9e-3 model units on 12 x 14 x 16; divided by 1 - max|d_x,x| (= 1 - 0.858 a / s = 0.897):
/// bound 2.2e-3 model units = 0.034 h.
///
/// Measured on lavapipe (GPU = CPU mirror): translation 1.4e-8 h, shear 4.8e-8 h, rotation
/// 1.2e-6 h, bump 1.15e-2 h from the exact inverse and 9.8e-6 h from the interpolant's.
///
/// Mutation seen to fail: invert.comp `evaluate` sampling at `frac + u * inv_h * (1, 1, 0.99)`
/// (z of the step shrunk by 1 %: the residual is measured the same wrong way, so every element
/// reports converged) -> "rotation about x GPU: 0.013874987603074374 h from the exact inverse
/// (bound 0.00005)"; sample.glsl `d[c] = lerp_p(c0, c1, tz.f * 0.9)` -> "rotation about x:
/// element [0, 7, 5] not converged".
#[test]
fn inverses_of_analytic_maps_match_their_exact_inverses() {
    let c = DVec3::splat(0.5);
    let t = DVec3::new(0.05, -0.03, 0.04);
    let k = 0.3;
    let r = DMat3::from_rotation_x(25f64.to_radians());
    let (a, s) = (0.03, 0.25);
    let bump = move |x: DVec3| a * (-(x - c).length_squared() / (s * s)).exp();
    let maps = [
        Map {
            name: "translation",
            displacement: Box::new(move |_| t),
            inverse: Box::new(move |y| y - t),
            bound_h: 5e-5,
        },
        Map {
            name: "shear x += k y",
            displacement: Box::new(move |x| DVec3::new(k * (x.y - c.y), 0.0, 0.0)),
            inverse: Box::new(move |y| DVec3::new(y.x - k * (y.y - c.y), y.y, y.z)),
            bound_h: 5e-5,
        },
        Map {
            name: "rotation about x",
            displacement: Box::new(move |x| r * (x - c) + c - x),
            inverse: Box::new(move |y| r.transpose() * (y - c) + c),
            bound_h: 5e-5,
        },
        Map {
            name: "bump",
            displacement: Box::new(move |x| DVec3::new(bump(x), 0.0, 0.0)),
            inverse: Box::new(move |y| {
                // Solve f(x) = x + bump(x, y.y, y.z) - y.x = 0; f' = 1 - 2 (x - c.x) bump / s^2 > 0.
                let mut x = DVec3::new(y.x, y.y, y.z);
                for _ in 0..50 {
                    let f = x.x + bump(x) - y.x;
                    let df = 1.0 - 2.0 * (x.x - c.x) * bump(x) / (s * s);
                    x.x -= f / df;
                }
                x
            }),
            bound_h: 0.034,
        },
    ];
    for map in &maps {
        let [(gpu, gpu_interp, n), (cpu, cpu_interp, _)] = inversion_error(map, [12, 14, 16]);
        eprintln!(
            "{}: GPU {gpu:.2e} h ({gpu_interp:.2e} h from the interpolant's inverse), CPU {cpu:.2e} h \
             ({cpu_interp:.2e} h) over {n} elements",
            map.name
        );
        assert!(n > 1000, "{}: only {n} elements inside the hull", map.name);
        for (who, err, err_interp) in [("GPU", gpu, gpu_interp), ("CPU", cpu, cpu_interp)] {
            assert!(err <= map.bound_h, "{} {who}: {err} h from the exact inverse (bound {})", map.name, map.bound_h);
            assert!(err_interp <= 5e-5, "{} {who}: {err_interp} h from the interpolant's inverse", map.name);
        }
    }
}
