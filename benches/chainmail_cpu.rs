//! CPU references of ChainMail (criterion). GPU timings come from `vkdeform run` and, later,
//! `vkdeform bench`, which time with timestamp queries.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use glam::{UVec3, Vec3};
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, ModelBox};
use vkdeform::reference::gibson::gibson_chainmail;
use vkdeform::reference::ldf::ldf_chainmail;
use vkdeform::reference::{parallel_chainmail, ChainMailSettings};

fn grabbed(n: u32) -> (DisplacementField, DisplacementField) {
    let g = GridGeometry::new(UVec3::splat(n), ModelBox::unit()).unwrap();
    let elems = g.nearest_eight(Vec3::splat(0.5));
    let mut start = DisplacementField::at_rest(g);
    start.grab(&elems, Vec3::ZERO, false);
    let mut f = start.clone();
    f.grab(&elems, Vec3::new(4.0, 2.0, 0.0) * g.spacing(), true);
    (start, f)
}

fn bench(c: &mut Criterion) {
    let co = Coefficients { amin: 0.8, amax: 1.25, shear: 0.15 };
    let mut group = c.benchmark_group("chainmail_cpu");
    group.sample_size(10);
    for n in [16u32, 32] {
        let (start, f) = grabbed(n);
        let coeff = vec![co; f.texels.len()];
        group.bench_with_input(BenchmarkId::new("parallel_rule", n), &n, |b, _| {
            b.iter(|| {
                let mut x = f.clone();
                parallel_chainmail(&mut x, &coeff, &ChainMailSettings::default(), &mut 1)
            })
        });
        group.bench_with_input(BenchmarkId::new("largest_displacement_first", n), &n, |b, _| {
            b.iter(|| {
                let mut x = f.clone();
                ldf_chainmail(&mut x, &coeff, &start, 1e-6)
            })
        });
        group.bench_with_input(BenchmarkId::new("gibson", n), &n, |b, _| {
            b.iter(|| {
                let mut x = f.clone();
                gibson_chainmail(&mut x, &coeff, 1e-6)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
