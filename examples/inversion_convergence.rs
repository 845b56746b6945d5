//! Iterations and accuracy of the inversion methods on rotations of the grid, from the CPU
//! reference (bit-identical to the GPU for the fixed point; see tests/relax_invert_gpu.rs).
//!
//! cargo run --example inversion_convergence

use glam::{Mat3, UVec3, Vec3};
use vkdeform::grid::{DisplacementField, GridGeometry, ModelBox};
use vkdeform::reference::invert::{invert, InvertMethod, InvertSettings};

fn main() {
    let g = GridGeometry::new(UVec3::new(32, 32, 4), ModelBox::unit()).unwrap();
    let h = g.spacing();
    println!("| rotation | method | iterations (max / mean) | not converged | error vs exact inverse (max, h) |");
    println!("| --- | --- | --- | --- | --- |");
    for deg in [20.0f32, 40.0, 50.0, 59.0, 61.0, 70.0, 85.0] {
        let r = Mat3::from_rotation_z(deg.to_radians());
        let c = g.model_box.extent * 0.5;
        let mut fwd = DisplacementField::at_rest(g);
        for i in 0..g.len() {
            let x = g.rest_position(g.coord(i));
            fwd.set_displacement(i, r * (x - c) + c - x);
        }
        let w_opt = deg.to_radians().cos();
        let methods: [(String, InvertSettings); 4] = [
            ("fixed point (paper)".into(), InvertSettings { method: InvertMethod::FixedPoint, ..Default::default() }),
            (
                "damped, w = 0.5".into(),
                InvertSettings { method: InvertMethod::FixedPoint, damping: 0.5, ..Default::default() },
            ),
            (
                format!("damped, w = cos θ = {w_opt:.2}"),
                InvertSettings { method: InvertMethod::FixedPoint, damping: w_opt, ..Default::default() },
            ),
            ("Newton (default)".into(), InvertSettings::default()),
        ];
        for (name, s) in methods {
            let (inv, stats) = invert(&fwd, g, None, &s);
            let mut err = 0.0f32;
            for i in 0..g.len() {
                let y = g.rest_position(g.coord(i));
                let x = r.transpose() * (y - c) + c;
                if x.cmplt(h * 0.5).any() || x.cmpgt(g.model_box.extent - h * 0.5).any() {
                    continue;
                }
                err = err.max(((y + inv.displacement(i)) - x).length() / h.min_element());
            }
            let _ = Vec3::ZERO;
            println!(
                "| {deg}° | {name} | {} / {:.1} | {} of {} | {:.1e} |",
                stats.iterations_max,
                stats.iterations_total as f64 / stats.elements as f64,
                stats.not_converged,
                stats.elements,
                err
            );
        }
    }
}
