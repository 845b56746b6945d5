//! CPU references of stages 3 to 5 (criterion): relaxation, inversion, the tissue box filter
//! and the pre-integration table, on the inputs the tests use. ChainMail's are in
//! chainmail_cpu.rs; GPU timings come from `vkdeform bench` (timestamp queries).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use glam::{UVec3, Vec3};
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, ModelBox, Region};
use vkdeform::reference::invert::{invert, InvertSettings};
use vkdeform::reference::preintegrate;
use vkdeform::reference::relax::{relax, RelaxRule, RelaxSettings};
use vkdeform::reference::{parallel_chainmail, tissue, ChainMailSettings};
use vkdeform::volume::transfer::OpticalTf;

/// A grid after a central grab pushed through ChainMail.
fn deformed(n: u32, co: Coefficients) -> (DisplacementField, Vec<Coefficients>) {
    let g = GridGeometry::new(UVec3::splat(n), ModelBox::unit()).unwrap();
    let elems = g.nearest_eight(Vec3::splat(0.5));
    let mut f = DisplacementField::at_rest(g);
    f.grab(&elems, Vec3::new(4.0, 2.0, 0.0) * g.spacing(), true);
    let coeff = vec![co; f.texels.len()];
    parallel_chainmail(&mut f, &coeff, &ChainMailSettings::default(), &mut 1);
    (f, coeff)
}

fn bench(c: &mut Criterion) {
    let co = Coefficients { amin: 0.8, amax: 1.25, shear: 0.15 };
    let mut group = c.benchmark_group("references_cpu");
    group.sample_size(10);
    for n in [16u32, 32] {
        let (f, coeff) = deformed(n, co);
        let all = Region { min: UVec3::ZERO, max: UVec3::splat(n) };
        for rule in [RelaxRule::Median, RelaxRule::Gibson] {
            let s = RelaxSettings {
                rule,
                band: 0.05,
                constrained: true,
                epsilon: 1e-6,
                schedule: Default::default(),
                local_sweeps: 2,
            };
            group.bench_with_input(BenchmarkId::new(format!("relax_5_passes_{rule:?}"), n), &n, |b, _| {
                b.iter(|| {
                    let mut x = f.clone();
                    relax(&mut x, &coeff, all, &s, 5)
                })
            });
        }
        group.bench_with_input(BenchmarkId::new("invert_newton", n), &n, |b, _| {
            b.iter(|| invert(&f, f.geometry, None, &InvertSettings::default()))
        });
    }
    let volume: Vec<f32> = (0..128u32 * 128 * 128).map(|i| (i % 977) as f32).collect();
    for n in [32u32, 64] {
        group.bench_with_input(BenchmarkId::new("tissue_box_filter_128_to", n), &n, |b, &n| {
            b.iter(|| tissue::box_filter(&volume, UVec3::splat(128), UVec3::splat(n)))
        });
    }
    let (tf, _) = OpticalTf::preset("ct-head").unwrap();
    let table = tf.table(256);
    group.bench_function("preintegration_table_256", |b| b.iter(|| preintegrate::table(&table, 256, 1.0 / 256.0)));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
