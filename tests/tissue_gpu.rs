//! The tissue-coefficient pass on the GPU against the CPU box filter and classification.

mod common;

use glam::{DVec3, UVec3};
use vkdeform::engine::Engine;
use vkdeform::grid::{Material, TissueCoefficients};
use vkdeform::reference::tissue::box_filter;
use vkdeform::scene::Storage;
use vkdeform::volume::phantom;

fn materials() -> Vec<Material> {
    vec![
        Material { name: "air".into(), range: Some([-2000.0, -300.0]), amin: 0.2, amax: 3.0, shear: 1.0, fixed: false },
        Material {
            name: "soft".into(),
            range: Some([-300.0, 200.0]),
            amin: 0.8,
            amax: 1.25,
            shear: 0.15,
            fixed: false,
        },
        Material {
            name: "bone".into(),
            range: Some([200.0, 450.0]),
            amin: 0.98,
            amax: 1.02,
            shear: 0.01,
            fixed: false,
        },
    ]
}

/// GPU against CPU classification, portably: the box filter's mean is an f32 sum in another
/// order on each side, so an element whose mean lies within rounding of a range edge may fall
/// either side. Sums of at most 64 voxels of at most 3000 HU differ by at most
/// 64 * 2^-24 * 3000 = 0.011 HU; mismatches are allowed only within 0.05 HU of an edge (none
/// seen on lavapipe). Each element's coefficients are its own material's, exactly (a lookup).
fn assert_classified_alike(gpu: &TissueCoefficients, cpu: &TissueCoefficients, means: &[f32], what: &str) -> usize {
    let edges: Vec<f32> = materials().iter().filter_map(|m| m.range).flatten().collect();
    let mut mismatched = 0;
    for i in 0..cpu.material.len() {
        if gpu.material[i] != cpu.material[i] {
            let near = edges.iter().map(|e| (e - means[i]).abs()).fold(f32::INFINITY, f32::min);
            assert!(
                near <= 0.05,
                "{what}: element {i} (mean {} HU, {near} HU from an edge): material {} vs {}",
                means[i],
                gpu.material[i],
                cpu.material[i]
            );
            mismatched += 1;
        }
        let m = &materials()[gpu.material[i] as usize];
        let c = gpu.coeff[i];
        assert!(
            (c.amin, c.amax, c.shear) == (m.amin, m.amax, m.shear),
            "{what}: element {i}: coefficients {c:?} are not material {}'s",
            m.name
        );
    }
    assert!(mismatched * 100 <= cpu.material.len(), "{what}: {mismatched} elements classified otherwise");
    mismatched
}

/// A dense and a bricked engine (8³ bricks) over `volume` with materials `mats`.
fn dense_and_bricked(
    ctx: &vkdeform::vk::Context,
    grid: UVec3,
    mats: &[Material],
    volume: &vkdeform::volume::Volume,
) -> (Engine, Engine) {
    let engine = |storage| {
        let mut s = common::scene(grid.to_array(), vec![], 10);
        s.materials = mats.to_vec();
        s.grid.storage = storage;
        s.grid.brick = Some(8);
        Engine::with_volume(ctx.clone(), s, volume.clone(), false).unwrap()
    };
    (engine(Storage::Dense), engine(Storage::Bricked))
}

fn case(vol: [u32; 3], grid: [u32; 3]) {
    let ctx = common::gpu();
    let volume = phantom::generate("head", UVec3::from_array(vol), DVec3::new(1.0, 1.2, 0.9)).unwrap();
    let mut scene = common::scene(grid, vec![], 10);
    scene.materials = materials();
    let engine = Engine::with_volume(ctx.clone(), scene, volume.clone(), false).unwrap();
    let gpu = engine.read_tissue().unwrap();
    let means = box_filter(&volume.data, volume.dims, UVec3::from_array(grid));
    let cpu = TissueCoefficients::classify(&means, &materials());
    let mismatched = assert_classified_alike(&gpu, &cpu, &means, "material index per element");
    // Cells mostly of bone (mean above 450 HU) lie above the last range: those elements are unmatched and take the last material.
    assert!((engine.tissue.unmatched.unwrap() as usize).abs_diff(cpu.unmatched) <= mismatched);
    assert!(cpu.unmatched > 0, "the phantom's pure bone cells must show up as unmatched");
    for m in 0..3u32 {
        assert!(cpu.material.contains(&m), "material {m} never chosen");
    }
    common::assert_clean(&ctx);
}

#[test]
fn grid_coarser_than_the_volume_averages_blocks() {
    case([40, 40, 40], [10, 10, 10]);
}

#[test]
fn grid_not_dividing_the_volume_and_finer_on_one_axis() {
    case([33, 20, 12], [10, 8, 16]);
}

/// A packed-index buffer smaller than the grid: the grid is classified three z-slices at a time
/// (the last slab is one slice) and every slab lands at its place in the index image.
#[test]
fn grids_larger_than_one_storage_buffer_are_classified_in_z_slabs() {
    use vkdeform::grid::ForwardGrid;
    use vkdeform::stages::tissue::{compute_in_slabs, VolumeImage};
    let ctx = common::gpu();
    let grid = UVec3::new(10, 8, 16);
    let volume = phantom::generate("head", UVec3::new(33, 20, 12), DVec3::new(1.0, 1.2, 0.9)).unwrap();
    let scene = common::scene(grid.to_array(), vec![], 10);
    let geometry = scene.geometry(volume.model_box().unwrap()).unwrap();
    let image = VolumeImage::upload(&ctx, &volume).unwrap();
    let forward = ForwardGrid::new(&ctx, geometry).unwrap();
    // Rows pad to whole words: 10 elements take 3 words (12 bytes); a slice is 8 rows.
    let slice_bytes = 3 * 4 * 8;
    let tissue = compute_in_slabs(&ctx, &image, volume.dims, &forward, &materials(), 3 * slice_bytes).unwrap();
    let gpu = tissue.read(&ctx, &image, &forward).unwrap();
    let means = box_filter(&volume.data, volume.dims, grid);
    let cpu = TissueCoefficients::classify(&means, &materials());
    let mismatched = assert_classified_alike(&gpu, &cpu, &means, "material index per element, slab by slab");
    assert!((tissue.unmatched.unwrap() as usize).abs_diff(cpu.unmatched) <= mismatched);
    common::assert_clean(&ctx);
}

/// A bricked grid classifies nothing at setup: a brick's elements are classified when it
/// becomes resident (`brick_init.comp`, into the material atlas). Made resident here: every
/// brick of a 20x24x17 grid (partial bricks at three faces), over a volume coarser on one axis
/// and finer on the others. Each resident element's material, as the kernels read it, is the
/// dense grid's (classified whole at setup by `tissue.comp`) and the CPU's box filter and
/// classification (within rounding of a range edge, as above); so is the whole grid classified
/// on demand (`read_tissue` of a bricked grid). The fixed flags follow the material.
///
/// Mutation seen to fail (`bash scripts/mutants.sh lazy-tissue-wrong-cell`): brick_init
/// classifies the element one cell over along x.
#[test]
fn a_bricked_grid_classifies_each_brick_as_it_becomes_resident_like_the_dense_grid() {
    let ctx = common::gpu();
    let grid = UVec3::new(20, 24, 17);
    let volume = phantom::generate("head", UVec3::new(33, 20, 40), DVec3::new(1.0, 1.2, 0.9)).unwrap();
    let mut mats = materials();
    mats[2].fixed = true;
    let (dense, bricked) = dense_and_bricked(&ctx, grid, &mats, &volume);
    assert!(bricked.tissue.lazy && bricked.tissue.unmatched.is_none(), "nothing classified at setup");
    assert_eq!(bricked.tissue.index.texel_count(), 1, "no material index over the whole grid");
    assert_eq!(bricked.read_resident_materials().unwrap().unwrap().len(), 0);
    let every: Vec<UVec3> = (0..grid.z)
        .step_by(4)
        .flat_map(|z| {
            (0..grid.y).step_by(4).flat_map(move |y| (0..grid.x).step_by(4).map(move |x| UVec3::new(x, y, z)))
        })
        .collect();
    bricked.forward.make_resident_around(&ctx, &every).unwrap();
    let resident = bricked.read_resident_materials().unwrap().unwrap();
    assert_eq!(resident.len(), (grid.x * grid.y * grid.z) as usize, "every element resident");
    let want = dense.read_tissue().unwrap();
    let means = box_filter(&volume.data, volume.dims, grid);
    let cpu = TissueCoefficients::classify(&means, &mats);
    let mut lazy = want.clone();
    let mut differ = 0;
    for &(e, m) in &resident {
        let i = dense.geometry.index(e);
        lazy.material[i] = m;
        lazy.coeff[i] = mats[m as usize].coefficients();
        lazy.fixed[i] = mats[m as usize].fixed;
        differ += usize::from(m != want.material[i]);
    }
    // Seen on lavapipe: identical to the dense grid's, element for element.
    assert_classified_alike(&lazy, &cpu, &means, "bricked, per brick");
    assert_classified_alike(&want, &cpu, &means, "dense");
    assert!(differ * 100 <= resident.len(), "{differ} elements classified otherwise than the dense grid");
    for m in 0..3u32 {
        assert!(cpu.material.contains(&m), "material {m} never chosen");
    }
    // The fixed flags the bricks were initialised with.
    let field = bricked.read_forward().unwrap();
    for (i, &fixed) in lazy.fixed.iter().enumerate() {
        assert_eq!(field.flags(i) & vkdeform::grid::field::FIXED_BIT != 0, fixed, "element {i}'s fixed flag");
    }
    assert!(lazy.fixed.iter().any(|&f| f) && lazy.fixed.iter().any(|&f| !f));
    // The whole grid on demand.
    let whole = bricked.read_tissue().unwrap();
    assert_classified_alike(&whole, &cpu, &means, "bricked, whole grid on demand");
    assert_eq!(whole.material, want.material, "the whole bricked grid on demand against the dense grid");
    common::assert_clean(&ctx);
}

/// Closed form, independent of the CPU box filter: every cell of `grid` covers `c`³ voxels
/// (the volume is `grid * c`), whose last quarter along z is 44 HU and the rest -16 HU, so each
/// cell's mean is exactly (-16 * 3 + 44) / 4 = -1 HU. The only material that holds -1 HU is
/// "target", [-1.5, -0.5]; "other" catches the rest. A box sum cut short before the end of its
/// cell (lavapipe's gallivm ends every loop of a subgroup's shader run, silently, after 65 535
/// iterations in all) leaves out some of the 44 HU voxels and misses the range: a quarter of a
/// cell's 44 HU voxels lower the mean by 11 HU. Bound: the volume is stored as R16_UNORM (texel
/// k/65535, read back as k/65535 * 65535 - 16 within 1e-5 HU of the integer), and f32 sums of at
/// most 64³ such values of magnitude at most 44 stay below 2^24 in magnitude (3.2e6 at most), so
/// each addition rounds by at most 0.125 and the mean by at most 0.125 + 1e-5 HU, well inside
/// the range's half-width of 0.5 HU.
fn two_layer_cells(grid: UVec3, c: u32) -> (vkdeform::volume::Volume, Vec<Material>) {
    let dims = grid * c;
    let mut data = Vec::with_capacity((dims.x * dims.y * dims.z) as usize);
    for z in 0..dims.z {
        let v = if z % c >= c * 3 / 4 { 44.0 } else { -16.0 };
        data.extend(std::iter::repeat_n(v, (dims.x * dims.y) as usize));
    }
    let volume = vkdeform::volume::Volume::new(dims, DVec3::ONE, data, "two-layer cells").unwrap();
    let mats = vec![
        Material { name: "target".into(), range: Some([-1.5, -0.5]), amin: 0.8, amax: 1.25, shear: 0.15, fixed: false },
        Material {
            name: "other".into(),
            range: Some([1000.0, 1001.0]),
            amin: 0.2,
            amax: 3.0,
            shear: 1.0,
            fixed: false,
        },
    ];
    (volume, mats)
}

/// Cells of 64³ = 262 144 voxels: four times lavapipe's loop cap for one element alone, and
/// `tissue.comp` classifies four elements per invocation. Dense grids (classified whole at
/// setup) and bricked grids (each brick as it becomes resident, brick_init.comp, and the whole
/// grid on demand) must give every element the material of the closed form, with no element
/// unmatched. The CPU box filter agrees (a second check, not the oracle).
#[test]
fn cells_of_many_voxels_are_summed_whole() {
    let ctx = common::gpu();
    let grid = UVec3::new(4, 2, 2);
    let (volume, mats) = two_layer_cells(grid, 64);
    let n = (grid.x * grid.y * grid.z) as usize;
    let means = box_filter(&volume.data, volume.dims, grid);
    assert!(means.iter().all(|&m| (m + 1.0).abs() <= 1e-4), "the CPU box filter: {means:?}");
    // Summed in several dispatches of at most SUM_ITERATIONS loop iterations each.
    let plan = vkdeform::stages::tissue::SumPlan::new(grid, volume.dims);
    assert_eq!((plan.cell_voxels(), plan.rows_per_dispatch, plan.dispatches), (262_144, 63, 66));
    let (dense, bricked) = dense_and_bricked(&ctx, grid, &mats, &volume);
    let got = dense.read_tissue().unwrap();
    assert_eq!(got.material, vec![0u32; n], "dense: every element is \"target\" (mean -1 HU)");
    assert_eq!(dense.tissue.unmatched, Some(0), "dense: no element unmatched");
    assert!(!bricked.tissue.lazy, "cells over LAZY_MAX_CELL_VOXELS: the bricked grid is classified at setup");
    assert_eq!(bricked.tissue.index.texel_count(), n as u64, "an index over the whole grid");
    let all: Vec<UVec3> = (0..n as u32).map(|i| UVec3::new(i % 4, (i / 4) % 2, i / 8)).collect();
    bricked.forward.make_resident_around(&ctx, &all).unwrap();
    let resident = bricked.read_resident_materials().unwrap().unwrap();
    assert_eq!(resident.len(), n, "every element resident");
    for (e, m) in resident {
        assert_eq!(m, 0, "bricked: element {e} as its brick became resident");
    }
    let whole = bricked.read_tissue().unwrap();
    assert_eq!(whole.material, vec![0u32; n], "bricked: the whole grid on demand");
    common::assert_clean(&ctx);
}

/// Dense relaxation reads each element's material and its six neighbours' as one packed texel
/// (`material_neighbours.comp`, `MaterialNeighbours`). The oracle: a 3 x 2 x 1 grid worked by
/// hand (materials in order of first appearance, A = 0, B = 1, C = 2):
///
/// ```text
///   y = 1:  B A A
///   y = 0:  A B C      (x = 0, 1, 2)
/// ```
///
/// Element (1, 0, 0) is B (1); its -x neighbour A (0), +x C (2), -y none (its own, 1), +y A (0),
/// -z and +z none (1, 1): nibbles from bit 0 up 1, 0, 2, 1, 0, 1, 1 = 0x1101201. Element
/// (0, 0, 0) is A: none, B, none, B, none, none = 0, 0, 1, 0, 1, 0, 0 = 0x0010100. Then a random
/// grid of 16 materials (the most four bits hold: material 15, nibbles 0xF) against the CPU twin
/// (reference::tissue::neighbour_codes), and one of 17, which keeps a placeholder and reads the
/// index instead.
#[test]
fn material_neighbours_pack_each_elements_six_neighbours() {
    use vkdeform::grid::Coefficients;
    use vkdeform::grid::ModelBox;
    use vkdeform::reference::tissue::neighbour_codes;
    let ctx = common::gpu();
    let [a, b, c] = [(0.8, 1.25, 0.15), (0.5, 2.0, 0.3), (0.95, 1.05, 0.02)].map(|(amin, amax, shear)| Coefficients {
        amin,
        amax,
        shear,
    });
    let coeff = vec![a, b, c, b, a, a];
    let tissue = TissueCoefficients { coeff, material: vec![0; 6], fixed: vec![false; 6], unmatched: 0 };
    let engine =
        Engine::with_coefficients(ctx.clone(), common::scene([3, 2, 1], vec![], 10), ModelBox::unit(), tissue, false)
            .unwrap();
    let n = engine.material_neighbours.as_ref().expect("a dense engine packs its materials");
    assert!(n.packed, "three materials fit four bits");
    let codes = n.read(&ctx).unwrap().unwrap();
    assert_eq!(engine.read_tissue().unwrap().material, vec![0, 1, 2, 1, 0, 0], "materials by first appearance");
    assert_eq!(codes[1], 0x0110_1201, "element (1, 0, 0), worked by hand");
    assert_eq!(codes[0], 0x0001_0100, "element (0, 0, 0), worked by hand");
    let material = engine.read_tissue().unwrap().material;
    assert_eq!(codes, neighbour_codes(&material, UVec3::new(3, 2, 1)), "the CPU twin on the hand-worked grid");

    let dims = [9, 7, 5];
    for (count, packed) in [(16, true), (17, false)] {
        let tissue = common::random_coefficients_of(dims, 31 + count as u64, count);
        let engine =
            Engine::with_coefficients(ctx.clone(), common::scene(dims, vec![], 10), ModelBox::unit(), tissue, false)
                .unwrap();
        let material = engine.read_tissue().unwrap().material;
        assert_eq!(*material.iter().max().unwrap() as usize, count - 1, "{count} materials, all used");
        let n = engine.material_neighbours.as_ref().unwrap();
        assert_eq!(n.packed, packed, "{count} materials");
        match n.read(&ctx).unwrap() {
            Some(codes) => assert_eq!(codes, neighbour_codes(&material, UVec3::from_array(dims)), "{count} materials"),
            None => assert_eq!(n.image.texel_count(), 1, "{count} materials: a one-texel placeholder"),
        }
    }
    common::assert_clean(&ctx);
}
