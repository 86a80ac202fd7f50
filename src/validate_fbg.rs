//! `endotwin validate fbg`: the FBG reconstruction against the twin's ground truth in Task 3
//! (the default fibre and noise), plus the analytic shapes.
//!
//! The twin's rod is driven along the Task 3 centreline by the physics validation's scripted
//! steering (insertion at 20 mm/s); its true strain and joint positions (in the fibre's base
//! frame) are recorded at the interrogator's rate, with a zero-order hold between physics steps,
//! and fed to [`compare::validate_fbg`], which samples a clean and a noisy
//! fibre and reconstructs with the controller's own `FbgShapeSensor`.

pub mod compare;

use anyhow::{Context, Result};
use endotwin_sim::body::ScopeBody;
use endotwin_sim::fibre::StrainField;
use endotwin_sim::phantom::Phantom;
use endotwin_sim::rng::SimRng;
use endotwin_sim::validate_physics::scripted_command;
use serde::Serialize;

use self::compare::{
    validate_fbg, validate_fbg_analytic, FbgTruthFrame, FbgValidationOptions, FbgValidationReport,
    NamedFbgReport,
};

use crate::scenario::Scenario;

/// The whole FBG validation.
#[derive(Debug, Clone, Serialize)]
pub struct FbgReport {
    /// Simulated seconds of the Task 3 insertion.
    pub twin_seconds: f64,
    /// Interrogator rate used, in Hz.
    pub rate_hz: f64,
    /// The twin (Task 3) report.
    pub twin: FbgValidationReport,
    /// Reports on the analytic shapes (straight, arc, helix, moving S-shape).
    pub analytic: Vec<NamedFbgReport>,
}

impl FbgReport {
    /// Whether the twin's noisy fibre meets the goals.
    pub fn pass(&self) -> bool {
        self.twin.noisy_meets_goals
    }

    /// A human-readable summary.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        let line = |name: &str, r: &FbgValidationReport| {
            format!(
                "{name:<22} clean: tip {:.2} mm ({:.3} %), shape mean {:.2} / max {:.2} mm, energy {:.2} %\n{:<22} noisy: tip {:.2} mm ({:.3} %), shape mean {:.2} / max {:.2} mm, energy {:.2} %\n",
                r.clean.tip_error_mm_mean, r.clean.tip_error_pct_mean, r.clean.shape_error_mm_mean, r.clean.shape_error_mm_max, r.clean.energy_error_pct_mean.unwrap_or(f64::NAN),
                "",
                r.noisy.tip_error_mm_mean, r.noisy.tip_error_pct_mean, r.noisy.shape_error_mm_mean, r.noisy.shape_error_mm_max, r.noisy.energy_error_pct_mean.unwrap_or(f64::NAN)
            )
        };
        s.push_str(&line(
            &format!("task3 twin ({:.0} s)", self.twin_seconds),
            &self.twin,
        ));
        for a in &self.analytic {
            s.push_str(&line(&a.shape, &a.report));
        }
        s.push_str(&format!("goals met (task3, noisy): {}\n", self.pass()));
        s
    }
}

/// Runs the validation on `scenario` (its phantom, endoscope and fibre).
pub fn run(scenario: &Scenario) -> Result<FbgReport> {
    let seconds = 20.0;
    let phantom = Phantom::from_config(&scenario.twin.phantom, std::path::Path::new("."))
        .context("loading the phantom")?;
    let mut rng = SimRng::new(scenario.seed).fork("body");
    let limits = endotwin_sim::validate_physics::validation_limits();
    let mut body = ScopeBody::new(
        &scenario.twin.endoscope,
        &scenario.twin.tendons,
        &scenario.twin.wheels,
        &scenario.twin.physics,
        &limits,
        &phantom,
        &mut rng,
    )
    .context("building the rod")?;
    let dt_ns = endotwin_hal::Stamp::ns_from_seconds(scenario.twin.physics.dt_s).max(1);
    let period_ns = endotwin_hal::Stamp::ns_from_seconds(1.0 / scenario.twin.fbg.rate_hz).max(1);
    let steps = (seconds / scenario.twin.physics.dt_s).round() as u64;
    let per_cmd = ((0.02 / scenario.twin.physics.dt_s).round() as u64).max(1);
    let mut frames = Vec::new();
    let mut cmd = [0.0, 0.0, 0.02];
    let (mut t_ns, mut next_ns) = (0u64, 0u64);
    for k in 0..steps {
        let truth = body.truth();
        if k % per_cmd == 0 {
            cmd = scripted_command(&truth, &phantom, 0.02);
        }
        while next_ns <= t_ns {
            let mut f = FbgTruthFrame::from_scope_truth(&truth, 0.0);
            f.t_ns = next_ns;
            frames.push(f);
            next_ns += period_ns;
        }
        body.step(cmd);
        t_ns += dt_ns;
    }
    let model = scenario.elastic_model();
    // The first second is left out: the rod settles from its straight initial pose into the
    // phantom under gravity (an undamped transient the filters need time to follow).
    let warmup_frames = (scenario.twin.fbg.rate_hz * 1.0).round() as usize;
    let opts = FbgValidationOptions {
        seed: scenario.seed,
        strain_field: StrainField::Cellwise,
        warmup_frames,
    };
    let twin = validate_fbg(
        &scenario.twin.fbg,
        &model,
        &scenario.shape_sensing,
        &frames,
        &opts,
    )
    .context("validating on the twin")?;
    let opts = FbgValidationOptions {
        strain_field: StrainField::Linear,
        ..opts
    };
    let analytic = validate_fbg_analytic(
        &scenario.twin.fbg,
        &model,
        &scenario.shape_sensing,
        &opts,
        4.0,
    )
    .context("validating on analytic shapes")?;
    Ok(FbgReport {
        twin_seconds: seconds,
        rate_hz: scenario.twin.fbg.rate_hz,
        twin,
        analytic,
    })
}
