//! The inverse grid in half precision (`grid.precision = "f16"`, RGBA16F): the GPU against its
//! CPU reference (which rounds the same way), the loss against single precision measured, the
//! stored residual honest (that of the rounded map), half the memory, and tiny moves.

mod common;

use glam::{IVec3, Vec3};
use vkdeform::engine::{Engine, FrameReport};
use vkdeform::grid::{Coefficients, DisplacementField, ModelBox};
use vkdeform::reference::invert::{inverse_to_forward_index, round_f16};
use vkdeform::reference::sample::trilinear;
use vkdeform::scene::{Precision, Scene};

const GRABS: [([f32; 3], [f32; 3]); 3] = [
    ([0.5, 0.5, 0.5], [0.15, 0.0, 0.0]),
    ([0.4, 0.55, 0.6], [0.1, -0.075, 0.05]),
    ([0.3, 0.3, 0.7], [0.0, 0.08, 0.08]),
];

fn scene(dims: [u32; 3], grabs: &[([f32; 3], [f32; 3])], precision: Precision, tol_h: f32) -> Scene {
    let grabs = grabs.iter().map(|&(at, mv)| common::grab(at, mv, false)).collect();
    let mut s = common::scene(dims, grabs, 1000);
    s.pipeline.relax_steps = 5;
    s.pipeline.invert_tol = tol_h;
    s.grid.precision = Some(precision);
    s
}

/// The residual of the stored map at every inverse element, recomputed on the host from the
/// read-back forward and inverse grids: |x + d(x) - y| / h_min with x = y + u.
fn recomputed_residuals(forward: &DisplacementField, inverse: &DisplacementField) -> Vec<f32> {
    let (nf, ni) = (forward.geometry.dims, inverse.geometry.dims);
    let h = forward.geometry.spacing();
    (0..inverse.geometry.len())
        .map(|idx| {
            let j = inverse.geometry.coord(idx);
            let (bx, fx) = inverse_to_forward_index(j.x, ni.x, nf.x);
            let (by, fy) = inverse_to_forward_index(j.y, ni.y, nf.y);
            let (bz, fz) = inverse_to_forward_index(j.z, ni.z, nf.z);
            let u = inverse.displacement(idx);
            let q = Vec3::new(fx, fy, fz) + u / h;
            let (d, _) = trilinear(forward, IVec3::new(bx, by, bz), q);
            (u + d).length() / h.min_element()
        })
        .collect()
}

fn max_u_h(f: &DisplacementField) -> f64 {
    let h = f.geometry.spacing().min_element() as f64;
    (0..f.geometry.len()).map(|i| f.displacement(i).abs().max_element() as f64 / h).fold(0.0, f64::max)
}

fn frames(engine: &mut Engine) -> Vec<FrameReport> {
    engine.scene.interactions.clone().iter().map(|it| engine.interact(it).unwrap()).collect()
}

#[test]
fn half_precision_inverse_matches_its_reference_and_its_loss_is_measured() {
    let ctx = common::gpu();
    let dims = [20, 20, 20];
    let coeff = common::uniform(dims, Coefficients { amin: 0.7, amax: 1.4, shear: 0.3 });
    // f16 cannot hold u to 1e-5 h: its rounding alone is up to 2^-12 |u| (|u| reaches 3 h
    // here), so its tolerance sits above that floor; f32 keeps the default 1e-5 h.
    let tol = 2e-3;
    let mut single = Engine::with_coefficients(
        ctx.clone(),
        scene(dims, &GRABS, Precision::F32, 1e-5),
        ModelBox::unit(),
        coeff.clone(),
        true,
    )
    .unwrap();
    let mut half =
        Engine::with_coefficients(ctx.clone(), scene(dims, &GRABS, Precision::F16, tol), ModelBox::unit(), coeff, true)
            .unwrap();
    assert!(half.inverse.is_half() && !single.inverse.is_half());
    assert_eq!(half.inverse.bytes() * 2, single.inverse.bytes(), "RGBA16F takes half the bytes");
    let fs = frames(&mut single);
    let fh = frames(&mut half);
    for (a, b) in fs.iter().zip(&fh) {
        let (va, vb) = (a.verification.as_ref().unwrap(), b.verification.as_ref().unwrap());
        // The forward grid is single precision in both: the same deformation.
        assert!(va.forward_max_diff_h < 1e-5 && vb.forward_max_diff_h < 1e-5);
        common::assert_passes_close(a.chainmail.passes, b.chainmail.passes, "f32 and f16 engines");
        // GPU and CPU round to the same half values (ties to even), a last-place flip aside.
        assert!(vb.inverse_max_diff_h <= 3e-3, "f16 GPU vs CPU {} h", vb.inverse_max_diff_h);
        assert!(vb.inverse_converged_mismatch <= 2, "{} mismatches", vb.inverse_converged_mismatch);
        assert_eq!(b.inverse.non_finite, 0);
        eprintln!(
            "f32: p99 {:.2e} max {:.2e} nc {}; f16: p99 {:.2e} max {:.2e} nc {} (cpu {})",
            a.inverse.p99_residual_h,
            a.inverse.max_residual_h,
            a.inverse.not_converged,
            b.inverse.p99_residual_h,
            b.inverse.max_residual_h,
            b.inverse.not_converged,
            vb.cpu_inverse.not_converged
        );
        // Where the forward map is steep, rounding u moves x + d(x) by (I + grad d) times the
        // rounding: a few elements end above the tolerance, the same ones on the CPU.
        assert_eq!(b.inverse.not_converged, vb.cpu_inverse.not_converged);
        assert!(b.inverse.not_converged * 100 <= b.inverse.elements, "{} not converged", b.inverse.not_converged);
        assert!(b.inverse.p99_residual_h <= tol as f64, "f16 p99 {} h", b.inverse.p99_residual_h);
        assert!(a.inverse.p99_residual_h <= 1e-4, "f32 p99 {} h", a.inverse.p99_residual_h);
        // The half-precision map is measurably worse, and bounded by its rounding.
        assert!(
            b.inverse.max_residual_h > a.inverse.max_residual_h,
            "{} vs {}",
            b.inverse.max_residual_h,
            a.inverse.max_residual_h
        );
        assert!(b.inverse.max_residual_h <= 5.0 * tol, "f16 max residual {} h", b.inverse.max_residual_h);
    }
    let (fwd, inv_s, inv_h) =
        (half.read_forward().unwrap(), single.read_inverse().unwrap(), half.read_inverse().unwrap());
    // Every stored u is a half value; the stored residual is that of the stored (rounded) map.
    let recomputed = recomputed_residuals(&fwd, &inv_h);
    for (t, r) in inv_h.texels.iter().zip(&recomputed) {
        for c in 0..3 {
            assert_eq!(t[c], round_f16(t[c]), "u is stored as f16");
        }
        assert!((t[3] - r).abs() <= 1e-3 * r.abs() + 1e-7, "stored residual {} vs recomputed {}", t[3], r);
    }
    // The loss: the f16 map against the f32 one, within a few roundings of the largest |u|.
    let h = fwd.geometry.spacing().min_element() as f64;
    let loss = (0..inv_s.geometry.len())
        .map(|i| (inv_h.displacement(i) - inv_s.displacement(i)).abs().max_element() as f64 / h)
        .fold(0.0, f64::max);
    let umax = max_u_h(&inv_s);
    assert!(umax > 1.0, "the grabs move the inverse by {umax} h");
    assert!(loss > 0.0 && loss <= 4.0 * umax / 2048.0, "f16 loss {loss} h for |u| up to {umax} h");
    common::assert_clean(&ctx);
}

#[test]
fn tiny_moves_survive_half_precision_with_the_loss_measured() {
    let ctx = common::gpu();
    let dims = [16, 16, 16];
    let h = 1.0 / 16.0;
    // 4e-3 h = 2.5e-4 model units: tiny against h, and every displacement the checks below
    // look at (at least half of it, 1.25e-4) is a normal f16 (smallest normal 6.1e-5). A
    // device may flush f16 denormals without float controls, so the test must not need them.
    let mv = 4e-3 * h;
    let coeff = common::uniform(dims, Coefficients { amin: 0.9, amax: 1.1, shear: 0.1 });
    let mut engines: Vec<Engine> = [Precision::F32, Precision::F16]
        .into_iter()
        .map(|p| {
            let mut s = scene(dims, &[([0.5, 0.5, 0.5], [mv, 0.0, 0.0])], p, 1e-5);
            s.pipeline.epsilon = 1e-6;
            Engine::with_coefficients(ctx.clone(), s, ModelBox::unit(), coeff.clone(), true).unwrap()
        })
        .collect();
    let reports: Vec<FrameReport> = engines.iter_mut().map(|e| frames(e).remove(0)).collect();
    for r in &reports {
        assert!(r.chainmail.converged);
        assert_eq!(r.inverse.non_finite, 0);
        assert_eq!(r.violation.non_finite, 0);
    }
    let inv: Vec<DisplacementField> = engines.iter().map(|e| e.read_inverse().unwrap()).collect();
    // Where the inverse moved by more than half the move (a normal f16), f16 keeps it to its
    // 10-bit mantissa: one ulp is at most 2^-10 = 0.1 % relative in any rounding mode; with the
    // inversion tolerance (1e-5 h against 2e-3 h: 0.5 %) the bound is 1 %. And it does move:
    // the tiny push is not lost.
    let (mut worst, mut count) = (0.0f64, 0);
    for i in 0..inv[0].geometry.len() {
        let (a, b) = (inv[0].displacement(i).x as f64, inv[1].displacement(i).x as f64);
        if a.abs() >= 0.5 * mv as f64 {
            count += 1;
            worst = worst.max((b - a).abs() / a.abs());
        }
    }
    eprintln!(
        "f16 tiny move: {count} elements, worst relative loss {worst:.2e}, residual {:.2e} h",
        reports[1].inverse.max_residual_h
    );
    assert!(count >= 8, "{count} elements moved by at least half the push");
    assert!(worst <= 0.01, "f16 relative loss {worst}");
    // The residual in f16 is at most the rounding's: one f16 ulp at 2.5e-4 is 2^-22 model
    // units, 3.8e-6 h.
    assert!(reports[1].inverse.max_residual_h <= 1e-5, "{} h", reports[1].inverse.max_residual_h);
    common::assert_clean(&ctx);
}
