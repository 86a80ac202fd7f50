//! Where the closed loop's wall time goes (`endotwin bench loop`): the twin and the depth
//! estimator wrapped in timers, driven by the same [`run_loop`] and an observer that does the
//! per-step work of [`crate::twin_run::run_scenario`] (truth, trace row, deep-region IoU).
//!
//! Timers only read the wall clock around calls; the simulation itself stays on its integer
//! clock, so the profiled run takes the same steps as an unprofiled one.

use std::cell::RefCell;
use std::path::Path;
use std::rc::Rc;
use std::time::Instant;

use anyhow::{Context, Result};
use endotwin_controller::{DepthError, DepthEstimator, DepthMap, GivenDepth};
use endotwin_hal::{
    Camera, CameraFrame, FbgInterrogator, FbgSample, MotorCommand, MotorState, Motors, Stamp,
};
use endotwin_sim::twin::{Twin, TwinError};
use serde::Serialize;

use crate::metrics::deep_region_iou;
use crate::runner::{run_loop, Flow, LoopConfig, Plant, PlantError};
use crate::scenario::Scenario;
use crate::twin_run::{build_with, trace_row};

/// Accumulated wall seconds per stage.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Breakdown {
    /// `advance_to`: rod physics, tendons, wheels, contacts.
    pub physics_s: f64,
    /// Camera `grab`: rendering and read-back.
    pub render_s: f64,
    /// FBG `read`: the fibre model.
    pub fbg_s: f64,
    /// Motor state and command.
    pub motors_s: f64,
    /// The depth estimator (for VDEN: preprocess + inference).
    pub depth_s: f64,
    /// The rest of `Navigator::step`: ROI, shape sensing, adaptation, MPC.
    pub controller_s: f64,
    /// The observer: truth, trace row, metrics.
    pub observer_s: f64,
    /// The whole loop.
    pub total_s: f64,
}

/// A profiled run.
#[derive(Debug, Clone, Serialize)]
pub struct Profile {
    /// Control steps.
    pub steps: u64,
    /// Simulated seconds.
    pub sim_s: f64,
    /// Real-time factor (simulated / wall seconds).
    pub real_time_factor: f64,
    /// Wall seconds per stage.
    pub breakdown: Breakdown,
    /// Milliseconds per control step per stage.
    pub per_step_ms: serde_json::Value,
    /// Why the run ended.
    pub reason: String,
}

type Times = Rc<RefCell<Breakdown>>;

struct TimedDepth {
    inner: Box<dyn DepthEstimator>,
    times: Times,
}

impl DepthEstimator for TimedDepth {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn estimate(&mut self, frame: &CameraFrame) -> Result<DepthMap, DepthError> {
        self.estimate_given(frame, None)
    }
    fn estimate_given(
        &mut self,
        frame: &CameraFrame,
        given: Option<GivenDepth<'_>>,
    ) -> Result<DepthMap, DepthError> {
        let t = Instant::now();
        let r = self.inner.estimate_given(frame, given);
        self.times.borrow_mut().depth_s += t.elapsed().as_secs_f64();
        r
    }
}

struct TimedTwin {
    twin: Twin,
    times: Times,
}

impl TimedTwin {
    fn time<T>(
        &mut self,
        f: impl FnOnce(&mut Twin) -> T,
        slot: impl FnOnce(&mut Breakdown) -> &mut f64,
    ) -> T {
        let t = Instant::now();
        let r = f(&mut self.twin);
        *slot(&mut self.times.borrow_mut()) += t.elapsed().as_secs_f64();
        r
    }
}

impl Camera for TimedTwin {
    type Error = TwinError;
    fn grab(&mut self, now: Stamp) -> Result<Option<CameraFrame>, TwinError> {
        self.time(|t| Camera::grab(t, now), |b| &mut b.render_s)
    }
}

impl FbgInterrogator for TimedTwin {
    type Error = TwinError;
    fn read(&mut self, now: Stamp) -> Result<Option<FbgSample>, TwinError> {
        self.time(|t| FbgInterrogator::read(t, now), |b| &mut b.fbg_s)
    }
}

impl Motors for TimedTwin {
    type Error = TwinError;
    fn state(&mut self) -> Result<MotorState, TwinError> {
        self.time(Motors::state, |b| &mut b.motors_s)
    }
    fn command(&mut self, cmd: &MotorCommand) -> Result<(), TwinError> {
        self.time(|t| Motors::command(t, cmd), |b| &mut b.motors_s)
    }
    fn halt(&mut self) -> Result<(), TwinError> {
        Motors::halt(&mut self.twin)
    }
}

impl Plant for TimedTwin {
    fn advance_to(&mut self, t: Stamp) -> Result<(), PlantError> {
        let t0 = Instant::now();
        self.twin.advance_to(t.t_ns);
        self.times.borrow_mut().physics_s += t0.elapsed().as_secs_f64();
        Ok(())
    }
    fn given_depth(&self) -> Option<GivenDepth<'_>> {
        self.twin.given_depth()
    }
}

/// Runs `s` (its goal, depth source and time limit as given) with every stage timed.
pub fn profile(s: &Scenario, base_dir: &Path) -> Result<Profile> {
    let times: Times = Rc::new(RefCell::new(Breakdown::default()));
    let tt = times.clone();
    let (twin, mut nav) = build_with(s, base_dir, move |d| {
        Box::new(TimedDepth {
            inner: d,
            times: tt,
        })
    })?;
    let goal_m = s
        .goal
        .progress_m
        .unwrap_or_else(|| twin.phantom().goal_s_m());
    let cfg = LoopConfig {
        period_ns: s.control_period_ns(),
        time_limit_ns: Stamp::ns_from_seconds(s.goal.time_limit_s),
        limits: s.twin.motors.clone(),
    };
    let mut plant = TimedTwin {
        twin,
        times: times.clone(),
    };
    let deep_fraction = s.controller.roi.deep_fraction;
    let mut trace = String::new();
    let mut last = Instant::now();
    let mut between_observers = 0.0;
    let wall = Instant::now();
    let summary = run_loop(&mut plant, &mut nav, &cfg, |p, r| {
        // Everything between the previous observer's end and here that the plant timers did
        // not see is the navigator's step (plus the loop's own bookkeeping).
        let since = last.elapsed().as_secs_f64();
        let t = Instant::now();
        let truth = p.twin.truth();
        trace.clear();
        trace.push_str(&trace_row(r, &truth));
        if let (Some(d), Some(ct)) = (&r.step.depth, p.twin.camera_truth()) {
            std::hint::black_box(deep_region_iou(d, &ct.depth_m, deep_fraction));
        }
        let flow = if truth.progress_m >= goal_m {
            Flow::Stop {
                success: true,
                reason: "goal reached".into(),
            }
        } else {
            Flow::Continue
        };
        let obs = t.elapsed().as_secs_f64();
        times.borrow_mut().observer_s += obs;
        between_observers += since;
        last = Instant::now();
        flow
    })
    .context("the profiled loop failed")?;
    let total = wall.elapsed().as_secs_f64();
    let mut b = times.borrow().clone();
    b.total_s = total;
    let plant_s = b.physics_s + b.render_s + b.fbg_s + b.motors_s;
    // The navigator's step = the loop's time outside the plant and the observer, less depth.
    b.controller_s = (between_observers - plant_s - b.depth_s).max(0.0);
    let sim_s = summary.end_ns as f64 * 1e-9;
    let n = summary.steps.max(1) as f64;
    let ms = |v: f64| (1e3 * v / n * 1000.0).round() / 1000.0;
    let per_step_ms = serde_json::json!({
        "physics": ms(b.physics_s), "render": ms(b.render_s), "fbg": ms(b.fbg_s), "motors": ms(b.motors_s),
        "depth": ms(b.depth_s), "controller": ms(b.controller_s), "observer": ms(b.observer_s), "total": ms(b.total_s),
    });
    Ok(Profile {
        steps: summary.steps,
        sim_s,
        real_time_factor: sim_s / total.max(1e-12),
        breakdown: b,
        per_step_ms,
        reason: summary.reason,
    })
}
