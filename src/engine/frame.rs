//! A frame: manipulation, ChainMail to equilibrium, relaxation, the constraint and fold check
//! and inversion, and its report (see docs/ALGORITHM.md for each stage).

use super::*;

impl Engine {
    /// Runs every interaction of the scene, one frame each, then idle relaxation (if enabled).
    pub fn run_scene(&mut self) -> Result<Vec<FrameReport>> {
        let interactions = self.scene.interactions.clone();
        let mut frames = interactions.iter().map(|i| self.interact(i)).collect::<Result<Vec<_>>>()?;
        if self.scene.pipeline.relax_idle_max_passes > 0 && !frames.is_empty() {
            frames.push(self.idle_relaxation()?);
        }
        Ok(frames)
    }

    pub fn interact(&mut self, it: &Interaction) -> Result<FrameReport> {
        match *it {
            Interaction::Grab { at, mv, hold } => {
                self.grab(Grab { at: Vec3::from_array(at), mv: Vec3::from_array(mv), hold })
            }
            Interaction::Drag { from, to, hold } => {
                self.drag(glam::Vec2::from_array(from), glam::Vec2::from_array(to), hold)
            }
        }
    }

    /// The paper's manipulation: a ray from pixel `from` through the deformed volume (the
    /// scene's camera and viewport) finds the first tissue; the move to pixel `to` at that
    /// depth becomes a grab of the elements nearest where that tissue rests.
    pub fn drag(&mut self, from: glam::Vec2, to: glam::Vec2, hold: bool) -> Result<FrameReport> {
        let settings = self.scene.render.settings();
        let view = self.scene.camera.view(self.geometry.model_box.extent, settings.width, settings.height);
        let (hit, pick_ms) = self.pick(&view, &settings, from)?;
        let mut pick = PickReport {
            from: from.to_array(),
            to: to.to_array(),
            hit: hit.is_some(),
            t: 0.0,
            deformed: [0.0; 3],
            rest: [0.0; 3],
            gpu_ms: pick_ms,
        };
        let Some(hit) = hit else {
            let mut report = self.relax_and_invert(0)?;
            report.kind = FrameKind::Drag;
            report.pick = Some(pick);
            report.manipulation_gpu_ms = pick_ms;
            return Ok(report);
        };
        pick.t = hit.t;
        pick.deformed = hit.deformed.to_array();
        pick.rest = hit.rest.to_array();
        let target = view.at_depth(to, hit.deformed);
        let at = hit.rest.clamp(Vec3::ZERO, self.geometry.model_box.extent);
        let mut report = self.grab(Grab { at, mv: target - hit.deformed, hold })?;
        report.kind = FrameKind::Drag;
        report.manipulation_gpu_ms += pick_ms;
        report.pick = Some(pick);
        Ok(report)
    }

    /// One frame: grab, ChainMail to equilibrium (or the cap), relaxation, check, inversion.
    /// Bricked: a grab the forward pool refused (undone, the state before it kept) is run again
    /// after the pool grew by a step, until it fits or the pool is at its budget.
    pub fn grab(&mut self, g: Grab) -> Result<FrameReport> {
        let mut grown = [0, 0];
        let mut growth_ms = 0.0;
        loop {
            let mut report = self.grab_once(g)?;
            grown[1] += report.pool_growths[1];
            growth_ms += report.pool_growth_ms;
            if report.status == FrameStatus::PoolFull && self.grow_forward()? {
                // The undone frame is not reported: the same frame runs again.
                self.frames -= 1;
                grown[0] += 1 + report.pool_growths[0];
                continue;
            }
            report.pool_growths = [grown[0] + report.pool_growths[0], grown[1]];
            report.pool_growth_ms = growth_ms;
            return Ok(report);
        }
    }

    fn grab_once(&mut self, g: Grab) -> Result<FrameReport> {
        let key = format!("interaction[{}]", self.frames);
        if !self.geometry.model_box.contains(g.at) {
            return Err(Error::input(&format!("{key}.at"), format!("grab point {} lies outside the model box", g.at)));
        }
        if !g.mv.is_finite() {
            return Err(Error::input(&format!("{key}.move"), format!("must be finite, got {}", g.mv)));
        }
        let pins_before = self.pins.clone();
        let entries = self.pins.entries_for(&self.geometry, &g);
        // Held pins of earlier grabs besides this grab's own: pins that can pull against each other.
        let own = self.geometry.nearest_eight(g.at);
        let several_sets = self.pins.pinned.iter().any(|(e, _)| !own.contains(e));
        let entering_violated = self.last_violation.violated_links > 0;
        self.forward.begin_frame(&self.ctx)?;
        let refused_before = self.forward.refused(&self.ctx)?;
        if self.forward.is_bricked() {
            // Each pin's brick, and those across the faces it touches, must be resident (per
            // pin: two pinned sets far apart do not ask for the bricks between them).
            let pins: Vec<UVec3> = self.pins.pinned.iter().map(|&(e, _)| e).collect();
            self.forward.make_resident_around(&self.ctx, &pins)?;
            let refused = self.forward.refused(&self.ctx)? - refused_before;
            if refused > 0 {
                // Not even the grabbed elements fit: nothing was grabbed.
                self.pins = pins_before;
                return self.pool_full_frame(g, refused, 0.0, PassReport::default(), 0, 0.0);
            }
        }
        let first_pass = self.chainmail.next_pass();
        let (forward, grab, timer) = (&self.forward, &self.grab, &self.timer);
        self.ctx.submit("stage 1: grab", |rec| {
            rec.reset_queries(timer, 0, 2);
            rec.write_timestamp(timer, 0);
            grab.record(rec, &entries, g.mv, first_pass)?;
            // ChainMail reads the grabbed image next. Declared before the stamp, so that its
            // barrier waits for the grab: lavapipe may otherwise stamp before the grab has run.
            rec.use_image(forward.current(), &[crate::vk::Access::ComputeRead]);
            rec.write_timestamp(timer, 1);
            Ok(())
        })?;
        let t = self.timer.ticks(2)?;
        let grab_ms = TimestampPool::ms_between(&t, 0, 1, self.ctx.info().timestamp_period_ns);
        let pinned = self.pins.elements();
        let mut initial = Region::EMPTY;
        for &e in &pinned {
            initial.include(e);
        }
        let mut initial = initial.grown(self.geometry.dims);
        let p = self.scene.pipeline.clone();
        let mut cm_settings = p.chainmail();
        if entering_violated {
            // Links an earlier frame left violated (pins that pulled against each other): rule on
            // every element they can touch again, so that a single grab does not inherit them.
            cm_settings.repair = true;
            initial = initial.union(&self.deformed.grown(self.geometry.dims));
        }
        let cm = self.chainmail.run(&self.ctx, &mut self.forward, initial, &cm_settings, p.batch)?;
        let cm_violation = self.check.run(&self.ctx, &self.forward, VIOLATION_TOL_H)?;
        let cm_check_ms = self.check.last_ms;
        let refused = self.forward.refused(&self.ctx)? - refused_before;
        // A refused brick costs a growth step while the pool can grow, even when the deformation
        // settled without it: the frame then runs on the grid a dense one would have (a brick
        // asked for by a move within the links' slack may be wanted by relaxation next). At the
        // budget, a deformation that settled without violations stands.
        if refused > 0 && (cm_violation.violated_links > 0 || !cm.report.converged || self.forward.can_grow()) {
            // The full pool cut the deformation short: undo it, keep the earlier state.
            self.forward.restore(&self.ctx, first_pass)?;
            self.pins = pins_before;
            if let Some(m) = &mut self.cpu {
                m.pass_counter = self.chainmail.next_pass();
            }
            return self.pool_full_frame(g, refused, grab_ms, cm.report, cm.batches, cm.gpu_ms);
        }
        self.deformed = self.deformed.union(&region_of(&cm.report));
        let mut cpu_cm = None;
        if let Some(m) = &mut self.cpu {
            manipulate::apply_cpu(&mut m.field, &entries, g.mv);
            // Benchmarks: the paper's global rule on the same input too (timed, and its
            // equilibrium against the schedule's).
            let global_input = (m.time_global_rule && cm_settings.schedule != ChainMailSchedule::Global)
                .then(|| (m.field.clone(), m.pass_counter));
            // Benchmarks time the reference three times (on copies of its input) and take the
            // median, as for the global rule below.
            let timing_input = m.time_global_rule.then(|| (m.field.clone(), m.pass_counter));
            let t0 = std::time::Instant::now();
            let r = reference::parallel_chainmail_over(
                &mut m.field,
                &m.coeff.coeff,
                &cm_settings,
                &mut m.pass_counter,
                initial,
            );
            let mut ms = t0.elapsed().as_secs_f64() * 1e3;
            if let Some((input, counter)) = timing_input {
                let mut times = vec![ms];
                for _ in 0..2 {
                    let (mut field, mut counter) = (input.clone(), counter);
                    let t1 = std::time::Instant::now();
                    reference::parallel_chainmail_over(&mut field, &m.coeff.coeff, &cm_settings, &mut counter, initial);
                    times.push(t1.elapsed().as_secs_f64() * 1e3);
                }
                times.sort_by(f64::total_cmp);
                ms = times[1];
            }
            cpu_cm = Some((r.passes, ms));
            m.global_rule = global_input.map(|(input, counter)| {
                // The median of three runs: one run's time on a shared machine varies by 2x.
                let settings = ChainMailSettings { schedule: ChainMailSchedule::Global, ..cm_settings };
                let mut times = Vec::new();
                let mut last = None;
                for _ in 0..3 {
                    let (mut field, mut counter) = (input.clone(), counter);
                    let t1 = std::time::Instant::now();
                    let rg = reference::parallel_chainmail_over(
                        &mut field,
                        &m.coeff.coeff,
                        &settings,
                        &mut counter,
                        initial,
                    );
                    times.push(t1.elapsed().as_secs_f64() * 1e3);
                    last = Some((rg.passes, field));
                }
                times.sort_by(f64::total_cmp);
                let (passes, field) = last.expect("three runs");
                GlobalRuleTiming { passes, ms: times[1], max_diff_h: super::max_diff_h(&field, &m.field) }
            });
        }
        let mut report = self.finish_frame(
            FrameKind::Grab,
            (p.relax_passes_per_frame(), p.relax()),
            cm.report,
            cm_violation,
            cm.batches,
            cm.gpu_ms,
            cpu_cm,
        )?;
        if report.status == FrameStatus::StuckWithViolations && !several_sets && entering_violated {
            report.status = FrameStatus::InheritedViolations;
        }
        report.at = g.at.to_array();
        report.mv = g.mv.to_array();
        report.manipulation_gpu_ms = grab_ms;
        report.bricks_refused += refused;
        report.check_gpu_ms += cm_check_ms;
        report.chainmail_processed = cm.processed_total;
        Ok(report)
    }

    /// The frame of a grab the full pool refused: the grid holds the state from before it; the
    /// check and the inversion run on that state (no relaxation).
    fn pool_full_frame(
        &mut self,
        g: Grab,
        refused: u32,
        grab_ms: f64,
        chainmail: PassReport,
        batches: u32,
        chainmail_gpu_ms: f64,
    ) -> Result<FrameReport> {
        let violation = self.check.run(&self.ctx, &self.forward, VIOLATION_TOL_H)?;
        let mut report = self.finish_frame(
            FrameKind::Grab,
            (0, self.scene.pipeline.relax()),
            chainmail,
            violation,
            batches,
            chainmail_gpu_ms,
            None,
        )?;
        report.status = FrameStatus::PoolFull;
        report.rolled_back = true;
        report.bricks_refused = refused;
        report.at = g.at.to_array();
        report.mv = g.mv.to_array();
        report.manipulation_gpu_ms = grab_ms;
        Ok(report)
    }

    /// Relaxation until the largest move is at most epsilon (or the idle cap), then check and
    /// inversion: what happens while no interaction is pending.
    pub fn idle_relaxation(&mut self) -> Result<FrameReport> {
        let settings = self.scene.pipeline.relax_idle();
        self.relax_then_invert(self.scene.pipeline.relax_idle_max_passes, settings)
    }

    /// A frame without interaction: up to `relax_passes` relaxation passes (0: none), then
    /// the constraint and fold check and the inversion.
    /// Its `chainmail_violation` is the state it started from (the last frame's final check), so
    /// links broken before it are reported as stuck, not as broken by this relaxation.
    /// Relaxation runs with a frame's settings (`PipelineSpec::relax`).
    pub fn relax_and_invert(&mut self, relax_passes: u32) -> Result<FrameReport> {
        let settings = self.scene.pipeline.relax();
        self.relax_then_invert(relax_passes, settings)
    }

    fn relax_then_invert(&mut self, relax_passes: u32, settings: RelaxSettings) -> Result<FrameReport> {
        self.forward.begin_frame(&self.ctx)?;
        let idle = PassReport { converged: true, ..Default::default() };
        let entering = self.last_violation;
        self.finish_frame(FrameKind::IdleRelaxation, (relax_passes, settings), idle, entering, 0, 0.0, None)
    }

    #[allow(clippy::too_many_arguments)]
    fn finish_frame(
        &mut self,
        kind: FrameKind,
        (relax_passes, relax_settings): (u32, RelaxSettings),
        chainmail: PassReport,
        chainmail_violation: ViolationReport,
        batches: u32,
        chainmail_gpu_ms: f64,
        cpu_chainmail: Option<(u32, f64)>,
    ) -> Result<FrameReport> {
        let p = self.scene.pipeline.clone();
        let relax_initial = self.deformed.grown(self.geometry.dims);
        let refused_before = self.forward.refused(&self.ctx)?;
        let relax = if relax_passes > 0 && !relax_initial.is_empty() {
            self.relax.run(&self.ctx, &mut self.forward, relax_initial, &relax_settings, relax_passes, p.batch)?
        } else {
            Default::default()
        };
        self.deformed = self.deformed.union(&region_of(&relax.report));
        if relax_passes > 0 {
            // Bricks whose elements and neighbours all came back to rest give their slots back.
            self.forward.release_at_rest(&self.ctx, self.scene.grid.release_epsilon)?;
        }
        let bricks_refused = self.forward.refused(&self.ctx)? - refused_before;
        let mut pool_growths = [0; 2];
        if bricks_refused > 0 && self.grow_forward()? {
            // Relaxation could not reach every brick it asked for: the result stands (as
            // before growth), and later frames find the room.
            pool_growths[0] += 1;
        }
        let violation = self.check.run(&self.ctx, &self.forward, VIOLATION_TOL_H)?;
        let mut inverse_refused_before = self.inverse.refused(&self.ctx)?;
        self.inverse.update_residency(&self.ctx, &self.forward, true)?;
        let mut inverse_bricks_refused = self.inverse.refused(&self.ctx)? - inverse_refused_before;
        while inverse_bricks_refused > 0 && self.grow_inverse()? {
            // The residency step again over the grown pool (it releases, then requests).
            pool_growths[1] += 1;
            inverse_refused_before = self.inverse.refused(&self.ctx)?;
            self.inverse.update_residency(&self.ctx, &self.forward, false)?;
            inverse_bricks_refused = self.inverse.refused(&self.ctx)? - inverse_refused_before;
        }
        let invert_settings = InvertSettings { half: self.inverse.is_half(), ..p.invert() };
        let inv = self.invert.run(&self.ctx, &self.forward, &self.inverse, &invert_settings)?;
        let status = if !chainmail.converged {
            FrameStatus::PassCap
        } else if chainmail_violation.violated_links > 0 {
            FrameStatus::StuckWithViolations
        } else if violation.violated_links > 0 {
            FrameStatus::RelaxationViolations
        } else {
            FrameStatus::Equilibrium
        };
        self.last_violation = violation;
        let verification = match &mut self.cpu {
            None => None,
            Some(m) => Some(m.verify_frame(
                &self.ctx,
                (&self.forward, &self.inverse),
                &p,
                (relax_initial, relax_passes, &relax_settings),
                &invert_settings,
                cpu_chainmail,
            )?),
        };
        let report = FrameReport {
            index: self.frames,
            kind,
            pick: None,
            manipulation_gpu_ms: 0.0,
            at: [0.0; 3],
            mv: [0.0; 3],
            pinned: self.pins.elements().iter().map(|e| e.to_array()).collect(),
            chainmail,
            status,
            chainmail_violation,
            batches,
            chainmail_gpu_ms,
            relax: relax.report,
            relax_gpu_ms: relax.gpu_ms,
            violation,
            inverse: inv.stats,
            invert_gpu_ms: inv.gpu_ms,
            check_gpu_ms: self.check.last_ms,
            chainmail_processed: 0,
            relax_processed: relax.processed_total,
            bricks_refused,
            rolled_back: false,
            inverse_bricks_refused,
            pool_growths,
            pool_growth_ms: std::mem::take(&mut self.growth_ms),
            verification,
        };
        self.frames += 1;
        Ok(report)
    }
}

fn region_of(r: &PassReport) -> Region {
    Region { min: r.region[0].into(), max: r.region[1].into() }
}
