//! `endotwin bench`: speed measurements (never asserted in tests).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use endotwin_sim::body::ScopeBody;
use endotwin_sim::phantom::Phantom;
use endotwin_sim::rng::SimRng;
use endotwin_sim::validate_physics::{scripted_command, PhysicsBench};
use serde_json::{json, Value};

use crate::env::{EnvOptions, TwinEnv};
use crate::scenario::{DepthSource, Scenario};
use crate::twin_run::{run_scenario, RunOptions};

/// Which benchmark.
#[derive(Debug, Clone, Copy)]
pub enum Which {
    /// Physics real-time factor.
    Physics,
    /// Render frames per second.
    Render,
    /// Closed-loop real-time factor.
    Loop,
    /// The Python environment's physics-only step rate (Rust side, no interpreter).
    Env,
}

/// The physics benchmark on `scenario`'s phantom, endoscope, tendons, wheels, physics and motor
/// limits: the rod alone (no camera, no controller) on one thread, inserting at 20 mm/s with the
/// physics validation's scripted steering for `seconds_sim` simulated seconds. Returns the
/// phantom's name and the figures. Uses the wall clock (benchmark only).
pub fn bench_physics(
    scenario: &Scenario,
    base_dir: &Path,
    seconds_sim: f64,
) -> Result<(String, PhysicsBench)> {
    let s = scenario;
    let phantom = Phantom::from_config(&s.twin.phantom, base_dir).context("loading the phantom")?;
    let limits = s.twin.motors.clone();
    // The body's own stream, as in the twin, so the rod starts as in a run with this seed.
    let mut rng = SimRng::new(s.seed).fork("body");
    let mut body = ScopeBody::new(
        &s.twin.endoscope,
        &s.twin.tendons,
        &s.twin.wheels,
        &s.twin.physics,
        &limits,
        &phantom,
        &mut rng,
    )
    .context("building the rod")?;
    let dt_s = s.twin.physics.dt_s;
    let steps = (seconds_sim / dt_s).round().max(1.0) as usize;
    let per_cmd = ((0.02 / dt_s).round() as usize).max(1);
    let (mut cmd, mut contacts, mut samples, mut step_time) =
        ([0.0, 0.0, 0.02], 0usize, 0usize, 0.0);
    for k in 0..steps {
        if k % per_cmd == 0 {
            let truth = body.truth();
            contacts += truth.contacts.len();
            samples += 1;
            cmd = scripted_command(&truth, &phantom, 0.02);
        }
        let t0 = Instant::now();
        body.step(cmd);
        step_time += t0.elapsed().as_secs_f64();
    }
    let bench = PhysicsBench {
        real_time_factor: steps as f64 * dt_s / step_time.max(1e-12),
        step_ms: 1e3 * step_time / steps as f64,
        links: s.twin.endoscope.links as usize,
        dt_s,
        steps,
        seconds_sim,
        solver_iterations: s.twin.physics.solver_iterations,
        joints: "impulse".into(),
        mean_contacts: contacts as f64 / samples.max(1) as f64,
        progress_m: body.truth().progress_m,
    };
    Ok((phantom.name.clone(), bench))
}

/// Runs one benchmark on `scenario`, returns its figures as JSON.
pub fn run(which: Which, scenario: &Scenario, base_dir: &Path) -> Result<Value> {
    match which {
        Which::Physics => {
            let (phantom, bench) = bench_physics(scenario, base_dir, 10.0)?;
            let mut v = serde_json::to_value(bench)?;
            if let Value::Object(m) = &mut v {
                m.insert("scenario".into(), json!(scenario.name));
                m.insert("phantom".into(), json!(phantom));
            }
            Ok(v)
        }
        Which::Render => {
            let phantom = Phantom::from_config(&scenario.twin.phantom, base_dir)
                .context("loading the phantom")?;
            let mut out = Vec::new();
            // The scenario's camera as configured and with level of detail toggled, and 256 x 256.
            let lod = scenario.twin.camera.level_of_detail;
            for (w, h, lod) in [
                (scenario.twin.camera.width, scenario.twin.camera.height, lod),
                (
                    scenario.twin.camera.width,
                    scenario.twin.camera.height,
                    !lod,
                ),
                (256, 256, lod),
            ] {
                let cam = endotwin_sim::config::CameraConfig {
                    width: w,
                    height: h,
                    ..scenario.twin.camera.clone()
                };
                let b = endotwin_sim::render::bench_render(
                    &phantom,
                    &cam,
                    &scenario.twin.lights,
                    200,
                    lod,
                )
                .context("rendering")?;
                out.push(serde_json::to_value(b)?);
            }
            Ok(json!({ "phantom": phantom.name, "runs": out }))
        }
        Which::Env => bench_env(scenario, base_dir, 300),
        Which::Loop => {
            let mut s = scenario.clone();
            s.goal.time_limit_s = 20.0;
            let t = Instant::now();
            let r = run_scenario(&s, base_dir, &RunOptions::default())?;
            let wall = t.elapsed().as_secs_f64();
            let profile = crate::loop_profile::profile(&s, base_dir)?;
            Ok(json!({
                "scenario": s.name,
                "depth_source": r.metrics.depth_source,
                "ort_threads": if s.depth.source == DepthSource::Vden { Some(s.depth.threads) } else { None },
                "method": r.metrics.method,
                "sim_seconds": r.metrics.steps as f64 / s.twin.camera.fps,
                "wall_seconds": wall,
                "real_time_factor": r.metrics.steps as f64 / s.twin.camera.fps / wall,
                "camera_fps": s.twin.camera.fps,
                "resolution": [s.twin.camera.width, s.twin.camera.height],
                "profile": profile,
            }))
        }
    }
}

/// The Gymnasium environment's step rate in physics-only mode (what `python/examples/
/// throughput.py` measures, without the interpreter): `steps` control steps with the fixed action
/// of that script, resetting when an episode ends. Reports the time in resets apart from the
/// time in steps, so the step rate is not hidden by episode set-up. Wall clock (benchmark only).
pub fn bench_env(scenario: &Scenario, base_dir: &Path, steps: usize) -> Result<Value> {
    let opts = EnvOptions {
        physics_only: true,
        goal_advance_m: Some(1.0),
        time_limit_s: Some(600.0),
        ..EnvOptions::default()
    };
    let t = Instant::now();
    let mut env = TwinEnv::new(scenario.clone(), base_dir, scenario.seed, opts)?;
    env.reset(Some(scenario.seed))?;
    let first_reset_s = t.elapsed().as_secs_f64();
    let action = [0.2, -0.1, 1.0];
    let (mut step_s, mut reset_s, mut resets, mut reasons) = (0.0, 0.0, 0usize, Vec::new());
    let mut step_cpu_s = 0.0;
    for _ in 0..steps {
        let (t, c) = (Instant::now(), thread_cpu_s());
        let o = env.step(&action)?;
        step_s += t.elapsed().as_secs_f64();
        step_cpu_s += thread_cpu_s() - c;
        if o.terminated || o.truncated {
            reasons.push(o.reason.clone());
            let t = Instant::now();
            env.reset(None)?;
            reset_s += t.elapsed().as_secs_f64();
            resets += 1;
        }
    }
    Ok(json!({
        "scenario": scenario.name,
        "steps": steps,
        "period_s": env.period_ns() as f64 * 1e-9,
        "first_reset_s": first_reset_s,
        "step_ms": 1e3 * step_s / steps as f64,
        "steps_per_s_without_resets": steps as f64 / step_s,
        "step_cpu_ms": 1e3 * step_cpu_s / steps as f64,
        "steps_per_cpu_s_without_resets": steps as f64 / step_cpu_s,
        "resets": resets,
        "reset_ms": if resets > 0 { 1e3 * reset_s / resets as f64 } else { 0.0 },
        "steps_per_s": steps as f64 / (step_s + reset_s),
        "episode_ends": reasons,
    }))
}

/// CPU time of the calling thread, s (the one-core figure when other work shares the machine).
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_THREAD_CPUTIME_ID exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}
