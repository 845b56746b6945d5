//! What the binary prints of a frame and of the grids' memory.

use vkdeform::engine::{FrameKind, FrameReport, FrameStatus, MemoryReport};

pub(crate) fn print_memory(m: &MemoryReport) {
    println!("  memory:");
    println!("    {}", m.forward.describe("forward grid"));
    println!("    {}", m.inverse.describe("inverse grid"));
}

pub(crate) fn yes(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}

pub(crate) fn print_frame(f: &FrameReport) {
    let status = match f.status {
        FrameStatus::Equilibrium => "equilibrium".to_string(),
        FrameStatus::StuckWithViolations => {
            format!("stuck: {} links still violated", f.chainmail_violation.violated_links)
        }
        FrameStatus::PassCap => {
            format!("NOT converged: pass cap reached, {} elements still moving", f.chainmail.last_moved)
        }
        FrameStatus::PoolFull => format!(
            "POOL FULL: {} brick allocations refused, the deformation could not spread; the grab was undone and the state before it kept",
            f.bricks_refused
        ),
        FrameStatus::InheritedViolations => format!(
            "INHERITED: {} links an earlier frame left violated could not all be restored",
            f.chainmail_violation.violated_links
        ),
        FrameStatus::RelaxationViolations => format!(
            "LINKS BROKEN by relaxation: {} links over tolerance after it (Jacobi schedule or unconstrained relaxation)",
            f.violation.violated_links
        ),
    };
    match f.kind {
        FrameKind::Grab => println!(
            "  frame {}: grab at {:?} move {:?}\n    chainmail: {} passes ({} batches), {} moves, {status}, {:.2} ms GPU",
            f.index, f.at, f.mv, f.chainmail.passes, f.batches, f.chainmail.moved_total, f.chainmail_gpu_ms
        ),
        FrameKind::IdleRelaxation => println!("  frame {}: idle relaxation", f.index),
        FrameKind::Drag => {
            let p = f.pick.as_ref().expect("a drag has a pick");
            if p.hit {
                println!(
                    "  frame {}: drag {:?} -> {:?}: hit tissue at depth {:.4} (rest {:.3?}), grab move {:.4?}\n    chainmail: {} passes ({} batches), {} moves, {status}, {:.2} ms GPU",
                    f.index, p.from, p.to, p.t, p.rest, f.mv, f.chainmail.passes, f.batches, f.chainmail.moved_total, f.chainmail_gpu_ms
                );
            } else {
                println!("  frame {}: drag {:?} -> {:?}: no collision (the ray met no tissue); nothing moved", f.index, p.from, p.to);
            }
        }
    }
    if f.bricks_refused > 0 && !f.rolled_back {
        println!(
            "    pool full: {} brick allocations refused; every link still holds, so the result stands",
            f.bricks_refused
        );
    }
    if f.pool_growths != [0, 0] {
        println!(
            "    pools grew: forward {} step(s), inverse {} step(s) in {:.1} ms (a grab the forward pool refused is run again after growing)",
            f.pool_growths[0], f.pool_growths[1], f.pool_growth_ms
        );
    }
    if f.inverse_bricks_refused > 0 {
        println!(
            "    INVERSE POOL FULL: {} inverse brick requests refused; where deformed tissue maps there the rendering shows it undeformed (raise --memory-budget)",
            f.inverse_bricks_refused
        );
    }
    let r = &f.relax;
    println!(
        "    relaxation: {} passes, {} moves, largest move {:.3e} h (last pass {:.3e} h){}, {:.2} ms GPU",
        r.passes,
        r.moved_total,
        r.peak_max_move_h,
        r.last_max_move_h,
        if r.converged { ", settled" } else { "" },
        f.relax_gpu_ms
    );
    let v = &f.violation;
    println!(
        "    constraints: largest link violation {:.3e} h, {} links over {:.0e} h, {} folded elements, {} non-finite",
        v.max_violation_h,
        v.violated_links,
        vkdeform::engine::VIOLATION_TOL_H,
        v.folded,
        v.non_finite
    );
    let i = &f.inverse;
    println!(
        "    inverse: residual p50 <= {:.2e} h, p99 <= {:.2e} h, max {:.3e} h, mean {:.3e} h over {} evaluated of {} elements; {} not converged; {} iterations at most; {:.2} ms GPU",
        i.p50_residual_h, i.p99_residual_h, i.max_residual_h, i.mean_residual_h, i.evaluated, i.elements, i.not_converged, i.iterations_max, f.invert_gpu_ms
    );
    if let Some(v) = &f.verification {
        println!(
            "    verify: CPU reference (chainmail {} passes in {:.1} ms, relaxation {} passes in {:.1} ms, inversion {:.1} ms); \
             largest GPU-CPU difference: forward {:.2e} h, inverse {:.2e} h, residual {:.2e} h",
            v.cpu_chainmail_passes,
            v.cpu_chainmail_ms,
            v.cpu_relax_passes,
            v.cpu_relax_ms,
            v.cpu_invert_ms,
            v.forward_max_diff_h,
            v.inverse_max_diff_h,
            v.residual_max_diff_h
        );
    }
}
