//! Issue 19, item 6: the adaptive image Jacobian Ĵ(q) (paper eq. visJnn / esti_visJnn,
//! `controller/src/adaptive.rs`) against the twin's own Jacobian of the same feature, measured
//! by finite differences in the twin.
//!
//! 1. The paper's controller runs on Task 1 (oracle depth) for [`RUN_S`] simulated seconds from
//!    zero weights: it explores, then adapts online. Every sent command is recorded. This is
//!    done at the scenario's seed and the next [`EXTRA_SEEDS`] (one thread each; the list can be
//!    set with `ENDOTWIN_IMAGE_JACOBIAN_SEEDS=1,2,3`): the servo is chaotic, so one run's figure
//!    sits on one trajectory, and a rounding-level change of the controller moves it as much as
//!    another seed does.
//! 2. States along that run are picked where q1 and q2 take their extreme and median values
//!    after adaptation (the "used range").
//! 3. At each state a replica of the twin is brought to exactly that state by replaying the
//!    recorded commands (the twin is deterministic: the replica's motor positions and tip pose
//!    are checked bit for bit), the motors are stopped, one axis is moved to q0 - δ and q0 + δ,
//!    and the feature the servo uses (the ROI centroid of `roi::extract` on the true depth,
//!    camera pixels) is measured at each after the scope has settled.
//! 4. Ĵ(q0) from the controller at that state, converted to px/rad (J_c = (W/2) J_n / qdot_max,
//!    see `adaptive.rs`), is compared with the finite-difference Jacobian over the q1, q2
//!    columns: ||Ĵ - J_fd||_F / ||J_fd||_F. The goal is 20 %, which the code meets at
//!    every state of six seeds (below) and which is reported per seed. The test bounds each
//!    seed's worst state by [`PER_SEED_LIMIT`] and the mean over the seeds of each seed's mean
//!    over its states by [`MEAN_LIMIT`], both from the spread over six seeds, and requires the wrong
//!    Jacobians (zero, negated, columns swapped) to be outside 20 % at every state. The q3
//!    column is measured (at the scenario's seed only) and reported.
//!
//! The twin's tendon drive has backlash (slack) and friction hysteresis, which the controller
//! does not know: a displacement that reverses the tendon's last motion first crosses a dead
//! band, so a plain ±δ difference from a moving state measures the dead band as much as the
//! kinematics. The difference is therefore taken on a monotone branch: the axis is first driven
//! past q0 ∓ (δ + b), b larger than the dead band, then through q0 ∓ δ to q0 ± δ without
//! reversing; once ascending, once descending, and the two slopes are averaged (which also
//! cancels a slow common drift of the settling scope).
//!
//! ## What was found and repaired (issue 19)
//!
//! `cargo test --release --locked --workspace --test image_jacobian -- --nocapture` (one seed
//! ~85 s; three seeds on two loaded cores ~200-250 s).
//!
//! * Before: Ĵ had the right structure and signs but was 7-11 x too small (relative error
//!   0.86-0.89 at 5 states, 12 s run). Exploration stopped at the absolute threshold
//!   sigma_min >= `explore_sigma` = 0.15 (t = 0.57 s), a tenth of the plant's 3.4; afterwards
//!   the servo moved the motors by ~1.6 % of their limit per step and eq. adaptive, whose rate
//!   scales with u^2, learned nothing more.
//! * The repair (controller/src/adaptive.rs `AdaptLaw`, controller/src/params.rs
//!   `ExploreStop`, `gamma_w_inv_servo`): the normalised (implicit-Euler / NLMS) form of
//!   eq. adaptive, stable at any gain, at Gamma_W^-1 = 600 during exploration; exploration
//!   ends when Ĵ averaged over the last whole dither pattern differs from the pattern before
//!   by less than 10 %, and the networks take that average (at this gain the instantaneous Ĵ
//!   swings ±25 % with the dither's phase: the scope's lag and the tendons' backlash); the
//!   servo then adapts at the former 30 (at 600 its motions inside the tendons' dead band
//!   shrank q1 -> v from 146 to 11 px/rad within 3.5 s and exploration restarted).
//! * After (Task 1, seed 1, oracle depth, planning, 20 s; before the MPC's passive-energy
//!   table): exploration ends at t = 10.3 s (it lasts at least two 4 s patterns),
//!   Ĵ ≈ [[10.5, -150], [134, 12]] px/rad at the four picked states against
//!   J_fd [[0.5..5.3, -140..-178], [113..168, -1..-11]]: relative error 0.176, 0.191, 0.154,
//!   0.162 (worst 0.191, little margin).
//! * Over seeds (December 2026, the same code, before the MPC's passive-energy table): seed 1
//!   is the favourable one. Worst state per seed 0.191, 0.289, 0.299, 0.280, 0.292, 0.258
//!   (seeds 1-6; 0.268 ± 0.040), mean over a seed's states 0.171, 0.221, 0.228, 0.227, 0.243,
//!   0.203 (0.216 ± 0.026; 0.207 over seeds 1-3): the 20 % goal holds at every state of one
//!   seed in six, and on average over states it is missed by a little. Exploration ends at
//!   the same step with the same Ĵ at every seed (t = 10.3 s); the runs part afterwards.
//! * With the MPC's passive-energy table (`EnergyModel::passive_table`: the same energies up
//!   to rounding, a different closed-loop path after exploration): worst state per seed 0.321,
//!   0.332, 0.209, 0.227, 0.262, 0.363 (0.286 ± 0.062), mean over a seed's states 0.236, 0.244,
//!   0.175, 0.186, 0.212, 0.238 (0.215 ± 0.029; 0.218 over seeds 1-3, the test's figure against
//!   [`MEAN_LIMIT`]; its largest worst state 0.332 against [`PER_SEED_LIMIT`]). The mean is
//!   that of the code before it; seed 1's worst (0.191 -> 0.321) is one draw of the spread.
//! * With the MPC's damping rescaled to the learned Jacobian (`servo_time_constant_s`, the
//!   scenarios' default with the repair since December 2026; the servo no longer chatters, so
//!   its motions stop undoing what exploration learned): worst state per seed 0.196, 0.182,
//!   0.181, 0.199, 0.186, 0.192 (seeds 1-6; 0.189 ± 0.008), mean over a seed's states 0.144,
//!   0.123, 0.139, 0.148, 0.144, 0.129 (0.138 ± 0.010). The 20 % goal holds at every state of
//!   all six seeds, the worst with little margin: the states just after exploration, where Ĵ
//!   is still the exploration's average (0.18-0.20); later states are at 0.07-0.15.
//! * What is left is mostly that J_fd varies by 30 % over the servo's range of q while Ĵ is
//!   nearly flat (the networks learned where the dither took them), and small positive
//!   off-diagonals.
//! * The q3 column is small and branch-dependent in the twin (J_fd from -27 to -546 px/m,
//!   under 1 px per mm of insertion); it is reported, not compared.

use std::path::Path;

use endotwin::runner::{run_loop_supervised, Flow, LoopConfig};
use endotwin::scenario::Scenario;
use endotwin::twin_run::build;
use endotwin_controller::depth::DepthKind;
use endotwin_controller::{roi, DepthMap, Law};
use endotwin_hal::{Camera, MotorCommand, Motors, Stamp};
use endotwin_sim::twin::Twin;
use nalgebra::Matrix2;

/// Simulated seconds of the closed-loop run (exploration to convergence takes about 10 s).
const RUN_S: f64 = 20.0;
/// States are taken only this long after the last exploration step (adaptation has had time).
const ADAPTED_AFTER_S: f64 = 2.0;
/// The goal on ||Ĵ - J_fd||_F / ||J_fd||_F, reported per seed. Wrong Jacobians (zero,
/// negated, columns swapped) must be outside it at every state.
const TOLERANCE: f64 = 0.20;
/// The bound on each seed's worst state: the worst state per seed is 0.189 ± 0.008 over six
/// seeds (module doc); this is that mean plus three standard deviations, rounded up (the goal
/// plus a tenth: a worst state is one draw of a chaotic servo's path). The paper's gradient
/// law with the sigma rule (0.86-0.89) and the wrong Jacobians (1 and more) are far outside.
const PER_SEED_LIMIT: f64 = 0.22;
/// The bound on the mean over the seeds of each seed's mean relative error over its states
/// (the accuracy figure): the per-seed mean is 0.138 ± 0.010 over six seeds; this is that mean
/// plus three standard deviations of a mean of three, rounded up. It holds the goal on average
/// with room to spare; the repair with the fixed mm^2 damping had 0.215 ± 0.029.
const MEAN_LIMIT: f64 = 0.16;
/// Seeds measured beside the scenario's own (the next ones).
const EXTRA_SEEDS: u64 = 2;
/// Half-step of the deflection differences, rad of motor angle. The tendon drive bends the
/// active section by 2 rad per rad of motor angle (pulley 10 mm, tendon offset 5 mm), and at
/// 128 px over 140 degrees the camera sees about 52 px per rad of view direction, so 0.1 rad
/// moves the feature by several pixels (well above the sub-pixel resolution of a centroid of
/// ~800 pixels), while the secant of 2δ = 0.2 rad is short against the 0.48 rad scale on which
/// the RBF basis lets Ĵ vary (centres 0.8 rad apart, width 0.6 of that).
const DELTA_RAD: f64 = 0.1;
/// Half-step of the insertion difference, m.
const DELTA_M: f64 = 0.003;
/// Pre-travel of the insertion before its branch, m (shaft compliance, wall friction).
const PRELOAD_M: f64 = 0.003;
/// Hold with the motors stopped before each measurement, s (the chain settles).
const SETTLE_S: f64 = 0.5;

/// One control step of the closed-loop run.
#[derive(Debug, Clone)]
struct Rec {
    t_ns: u64,
    sent: [f64; 3],
    q: [f64; 3],
    jn: [[f64; 3]; 2],
    y: Option<[f64; 2]>,
    /// The raw ROI centroid of this step's frame (before the tracker's low-pass), px.
    p: Option<[f64; 2]>,
    law: Law,
    tip: [f64; 3],
}

fn scenario() -> (Scenario, &'static Path) {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task1.toml")).expect("task1 loads");
    s.depth.source = endotwin::scenario::DepthSource::Oracle;
    s.goal.time_limit_s = RUN_S;
    // The identification the scenarios run (issue 19's repair, their default since the MPCs'
    // damping follows the learned Jacobian): the normalised law at Gamma_W^-1 = 600 while
    // exploring, exploration until the pattern-averaged estimate has converged, 30 once the
    // servo runs and for the shape predictor (controller/src/params.rs). Checked, not set, so
    // that this test measures what the scenarios do.
    let c = &s.controller;
    assert!(
        c.adapt_law == endotwin_controller::AdaptLaw::Normalised
            && c.explore_stop == endotwin_controller::ExploreStop::Converged
            && c.gamma_w_inv == 600.0
            && c.gamma_w_inv_servo == Some(30.0)
            && c.shape_gamma_inv == Some(30.0)
            && c.mpc.servo_time_constant_s.is_some(),
        "scenarios/task1.toml's identification changed: update this test"
    );
    (s, dir)
}

/// The closed-loop run; returns every step and the navigator's final Jacobian network.
fn closed_loop(
    s: &Scenario,
    dir: &Path,
) -> (Vec<Rec>, endotwin_controller::adaptive::ImageJacobianNet) {
    let (mut twin, mut nav) = build(s, dir).expect("twin and navigator");
    let cfg = LoopConfig {
        period_ns: s.control_period_ns(),
        time_limit_ns: Stamp::ns_from_seconds(RUN_S),
        limits: s.twin.motors.clone(),
    };
    let mut supervisor = s.supervisor();
    let mut recs = Vec::new();
    let summary = run_loop_supervised(&mut twin, &mut nav, &cfg, &mut supervisor, |tw, r| {
        let t = &r.step.telemetry;
        let tip = tw.truth().camera.translation.vector;
        recs.push(Rec {
            t_ns: r.frame.stamp.t_ns,
            sent: r.sent.velocity,
            q: r.frame.motors.position,
            jn: t.jacobian_n,
            y: t.y,
            p: r.step.roi.as_ref().map(|roi| roi.centroid),
            law: t.law,
            tip: [tip.x, tip.y, tip.z],
        });
        Flow::Continue
    })
    .expect("the loop runs");
    assert_eq!(
        summary.reason, "time limit reached",
        "the run must not stop early"
    );
    let net = nav.state().image_net.clone().expect("networks");
    (recs, net)
}

/// A replica of the twin at the state of step `k` (before that step's command is applied).
fn replica(s: &Scenario, dir: &Path, recs: &[Rec], k: usize) -> Twin {
    let mut tw = Twin::new(&s.twin, s.seed, dir).expect("replica twin");
    for r in &recs[..k] {
        tw.advance_to(r.t_ns);
        Motors::command(
            &mut tw,
            &MotorCommand {
                stamp: Stamp::new(r.t_ns, 0),
                velocity: r.sent,
            },
        )
        .unwrap();
    }
    tw.advance_to(recs[k].t_ns);
    let q = Motors::state(&mut tw).unwrap().position;
    let tip = tw.truth().camera.translation.vector;
    assert_eq!(q, recs[k].q, "the replay reproduces the motors of step {k}");
    assert_eq!(
        [tip.x, tip.y, tip.z],
        recs[k].tip,
        "the replay reproduces the tip of step {k}"
    );
    tw
}

/// Drives a replica with position moves at the control rate.
struct Probe {
    tw: Twin,
    t_ns: u64,
    period_ns: u64,
}

impl Probe {
    fn send(&mut self, v: [f64; 3]) {
        Motors::command(
            &mut self.tw,
            &MotorCommand {
                stamp: Stamp::new(self.t_ns, 0),
                velocity: v,
            },
        )
        .unwrap();
        self.t_ns += self.period_ns;
        self.tw.advance_to(self.t_ns);
    }

    fn q(&mut self) -> [f64; 3] {
        Motors::state(&mut self.tw).unwrap().position
    }

    fn hold(&mut self, secs: f64) {
        let n = (secs * 1e9 / self.period_ns as f64).ceil() as usize;
        for _ in 0..n {
            self.send([0.0; 3]);
        }
    }

    /// Moves axis `a` to `target`, the others commanded still. A proportional position servo
    /// with gain 5 /s (time constant 0.2 s, ten times the motors' 20 ms lag and six control
    /// periods) approaches the target from one side without overshoot: a reversal would put
    /// the tendon back into its dead band.
    fn move_to(&mut self, a: usize, target: f64, vcap: f64, tol: f64) {
        for _ in 0..400 {
            let err = target - self.q()[a];
            if err.abs() < tol {
                break;
            }
            let mut v = [0.0; 3];
            v[a] = (5.0 * err).clamp(-vcap, vcap);
            self.send(v);
        }
        self.send([0.0; 3]);
    }

    /// The servo's feature in this state: the ROI centroid (camera pixels) on the true depth.
    fn feature(
        &mut self,
        params: &endotwin_controller::RoiParams,
        prev: Option<[f64; 2]>,
    ) -> [f64; 2] {
        let frame = Camera::grab(&mut self.tw, Stamp::new(self.t_ns, 0))
            .expect("render")
            .expect("a frame");
        let ct = self.tw.camera_truth().expect("camera truth");
        let depth = DepthMap {
            width: frame.width,
            height: frame.height,
            values: ct.depth_m.clone(),
            kind: DepthKind::MetricRay,
        };
        roi::extract(&depth, params, prev)
            .expect("the lumen is in view")
            .centroid
    }
}

/// Column `a` of the twin's Jacobian at the state of step `k`, px per unit of q_a, on the
/// branch that ascends (`dir` = 1) or descends (-1) through q0.
fn fd_column(s: &Scenario, base: &Path, recs: &[Rec], k: usize, a: usize, dir: f64) -> [f64; 2] {
    let (delta, pre, vcap, tol) = if a < 2 {
        // The dead band in motor angle: slack plus a few hysteresis lengths (the Dahl lag
        // saturates over its length h), through the pulley radius; 1.5 times that.
        let t = &s.twin.tendons;
        let b = 1.5 * (t.slack_m + 3.0 * t.hysteresis_m) / t.pulley_radius_m;
        (DELTA_RAD, b, 0.5, 1e-4)
    } else {
        (DELTA_M, PRELOAD_M, 0.01, 1e-5)
    };
    let mut p = Probe {
        tw: replica(s, base, recs, k),
        t_ns: recs[k].t_ns,
        period_ns: s.control_period_ns(),
    };
    p.hold(0.1);
    let c = recs[k].q[a];
    p.move_to(a, c - dir * (delta + pre), vcap, tol);
    p.move_to(a, c - dir * delta, vcap, tol);
    p.hold(SETTLE_S);
    let (q1, y1) = (p.q(), p.feature(&s.controller.roi, recs[k].y));
    p.move_to(a, c + dir * delta, vcap, tol);
    p.hold(SETTLE_S);
    let (q2, y2) = (p.q(), p.feature(&s.controller.roi, recs[k].y));
    let dq = q2[a] - q1[a];
    assert!(dq * dir > 1.5 * delta, "axis {a} moved {dq}");
    [(y2[0] - y1[0]) / dq, (y2[1] - y1[1]) / dq]
}

/// The closed loop's own effective Jacobian: least squares of the feature's change over `lag`
/// steps on the motors' change over the same steps (all three axes), over steps `from..`, for
/// the raw centroid (`raw`) or the tracker's filtered feature. px/rad, px/rad, px/m.
fn effective_jacobian(recs: &[Rec], from: usize, lag: usize, raw: bool) -> [[f64; 3]; 2] {
    let mut qq = nalgebra::Matrix3::<f64>::zeros();
    let mut pq = nalgebra::Matrix2x3::<f64>::zeros();
    for i in from..recs.len().saturating_sub(lag) {
        let (a, b) = (&recs[i], &recs[i + lag]);
        let f = |r: &Rec| if raw { r.p } else { r.y };
        let (Some(ya), Some(yb)) = (f(a), f(b)) else {
            continue;
        };
        let dq = nalgebra::Vector3::new(b.q[0] - a.q[0], b.q[1] - a.q[1], b.q[2] - a.q[2]);
        let dy = nalgebra::Vector2::new(yb[0] - ya[0], yb[1] - ya[1]);
        qq += dq * dq.transpose();
        pq += dy * dq.transpose();
    }
    let j = pq * qq.try_inverse().unwrap_or_else(nalgebra::Matrix3::zeros);
    [
        [j[(0, 0)], j[(0, 1)], j[(0, 2)]],
        [j[(1, 0)], j[(1, 1)], j[(1, 2)]],
    ]
}

fn rel(jhat: &Matrix2<f64>, jfd: &Matrix2<f64>) -> f64 {
    (jhat - jfd).norm() / jfd.norm()
}

/// Picks the states: after adaptation, where q1 and q2 are smallest and largest, and the one
/// nearest their medians.
/// The first step counted as adapted: [`ADAPTED_AFTER_S`] after the last exploration step.
fn pick_first(recs: &[Rec], period_s: f64) -> usize {
    let last_explore = recs
        .iter()
        .rposition(|r| r.law == Law::Explore)
        .map_or(0, |i| i + 1);
    last_explore + (ADAPTED_AFTER_S / period_s).round() as usize
}

fn pick_states(recs: &[Rec], period_s: f64) -> Vec<usize> {
    let first = pick_first(recs, period_s);
    let cand: Vec<usize> = (first..recs.len())
        .filter(|&i| recs[i].law == Law::Mpc && recs[i].y.is_some())
        .collect();
    assert!(
        cand.len() > 30,
        "too few adapted steps ({} after step {first})",
        cand.len()
    );
    let by = |a: usize, max: bool| {
        *cand
            .iter()
            .max_by(|&&i, &&j| {
                let o = recs[i].q[a].total_cmp(&recs[j].q[a]);
                if max {
                    o
                } else {
                    o.reverse()
                }
            })
            .unwrap()
    };
    let med = |a: usize| {
        let mut v: Vec<f64> = cand.iter().map(|&i| recs[i].q[a]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (m1, m2) = (med(0), med(1));
    let mid = *cand
        .iter()
        .min_by(|&&i, &&j| {
            let d = |k: usize| (recs[k].q[0] - m1).hypot(recs[k].q[1] - m2);
            d(i).total_cmp(&d(j))
        })
        .unwrap();
    let mut v = vec![mid, by(0, false), by(0, true), by(1, false), by(1, true)];
    v.sort();
    v.dedup();
    v
}

/// One seed's measurement: the relative error at each picked state, and the report's lines.
struct SeedResult {
    seed: u64,
    errors: Vec<f64>,
    lines: Vec<String>,
    wall_s: f64,
}

impl SeedResult {
    fn worst(&self) -> f64 {
        self.errors.iter().copied().fold(0.0, f64::max)
    }

    fn mean(&self) -> f64 {
        self.errors.iter().sum::<f64>() / self.errors.len().max(1) as f64
    }
}

/// Steps 1-4 of the module doc for the scenario with seed `seed` (and the q3 column's finite
/// differences with `with_q3`).
fn measure(seed: u64, with_q3: bool) -> SeedResult {
    let wall = std::time::Instant::now();
    let (mut s, dir) = scenario();
    s.seed = seed;
    let (recs, net) = closed_loop(&s, dir);
    let period_s = s.control_period_ns() as f64 * 1e-9;
    let states = pick_states(&recs, period_s);
    let half = s.twin.camera.width as f64 / 2.0;
    let vmax = s.twin.motors.velocity_max;
    // Ĵ in physical units: J_c[:, a] = (W/2) J_n[:, a] / qdot_max[a] (px/rad, px/m).
    let phys = |jn: [[f64; 3]; 2]| {
        let mut j = [[0.0; 3]; 2];
        for i in 0..2 {
            for a in 0..3 {
                j[i][a] = half * jn[i][a] / vmax[a];
            }
        }
        j
    };
    let d2 = |j: [[f64; 3]; 2]| Matrix2::new(j[0][0], j[0][1], j[1][0], j[1][1]);
    let mut errors = Vec::new();
    let mut lines = Vec::new();
    let say = |lines: &mut Vec<String>, line: String| {
        eprintln!("seed {seed}: {line}");
        lines.push(line);
    };
    // What the closed loop itself shows (the data the adaptation sees): the effective gain of
    // the feature on the motors over 1, 5 and 15 control steps, and how the deflection motors
    // move (per-step travel, reversals) against the tendon's dead band.
    let first = states[0].min(pick_first(&recs, period_s));
    if let Some(i) = recs.iter().rposition(|r| r.law == Law::Explore) {
        let j = phys(recs[i].jn);
        let line = format!(
            "exploration ended at step {i} (t {:.2} s) with J^ [[{:.1}, {:.1}], [{:.1}, {:.1}]] px/rad",
            recs[i].t_ns as f64 * 1e-9,
            j[0][0], j[0][1], j[1][0], j[1][1]
        );
        say(&mut lines, line);
    }
    for lag in [1usize, 5, 15] {
        for raw in [true, false] {
            let j = effective_jacobian(&recs, first, lag, raw);
            let line = format!(
                "closed loop from step {first}, lag {lag} ({}): J_eff [[{:.1}, {:.1}], [{:.1}, {:.1}]] px/rad, q3 [{:.0}, {:.0}] px/m",
                if raw { "raw centroid" } else { "filtered feature" },
                j[0][0], j[0][1], j[1][0], j[1][1], j[0][2], j[1][2]
            );
            say(&mut lines, line);
        }
    }
    {
        let t = &s.twin.tendons;
        let mut steps: Vec<f64> = Vec::new();
        let mut reversals = [0usize; 2];
        for i in first + 1..recs.len() - 1 {
            for (a, n) in reversals.iter_mut().enumerate() {
                let d0 = recs[i].q[a] - recs[i - 1].q[a];
                let d1 = recs[i + 1].q[a] - recs[i].q[a];
                if d0 * d1 < 0.0 {
                    *n += 1;
                }
            }
            steps.push((recs[i + 1].q[0] - recs[i].q[0]).hypot(recs[i + 1].q[1] - recs[i].q[1]));
        }
        steps.sort_by(f64::total_cmp);
        let dur = (recs.len() - first) as f64 * period_s;
        let (lo1, hi1, lo2, hi2) = recs[first..].iter().fold(
            (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ),
            |(a, b, c, d), r| (a.min(r.q[0]), b.max(r.q[0]), c.min(r.q[1]), d.max(r.q[1])),
        );
        let line = format!(
            "deflection motion from step {first}: q1 in [{lo1:.3}, {hi1:.3}], q2 in [{lo2:.3}, {hi2:.3}] rad; \
             median |dq'| per step {:.4} rad; reversals per s q1 {:.1}, q2 {:.1}; tendon slack {:.3} rad, \
             hysteresis length {:.3} rad of motor angle",
            steps[steps.len() / 2],
            reversals[0] as f64 / dur,
            reversals[1] as f64 / dur,
            t.slack_m / t.pulley_radius_m,
            t.hysteresis_m / t.pulley_radius_m,
        );
        say(&mut lines, line);
    }
    for &k in &states {
        let r = &recs[k];
        let mut fd = [[0.0; 3]; 2];
        let mut asym = [[0.0; 2]; 2];
        // The q3 column (reported, not compared) only at the scenario's own seed: a third of the
        // replicas, and the test's time.
        for a in 0..if with_q3 { 3 } else { 2 } {
            let up = fd_column(&s, dir, &recs, k, a, 1.0);
            let down = fd_column(&s, dir, &recs, k, a, -1.0);
            for i in 0..2 {
                fd[i][a] = 0.5 * (up[i] + down[i]);
            }
            if a < 2 {
                asym[a] = [up[0] - down[0], up[1] - down[1]];
            }
        }
        let jhat = phys(r.jn);
        let jfin = {
            let j = net.jacobian([r.q[0], r.q[1]]);
            phys([
                [j[(0, 0)], j[(0, 1)], j[(0, 2)]],
                [j[(1, 0)], j[(1, 1)], j[(1, 2)]],
            ])
        };
        let (jh, jf, jl) = (d2(jhat), d2(fd), d2(jfin));
        let e = rel(&jh, &jf);
        errors.push(e);
        // The comparison can fail: wrong Jacobians are far outside the tolerance.
        let swapped = Matrix2::new(jh[(0, 1)], jh[(0, 0)], jh[(1, 1)], jh[(1, 0)]);
        let wrong = [
            ("zero", rel(&Matrix2::zeros(), &jf)),
            ("negated", rel(&(-jh), &jf)),
            ("columns swapped", rel(&swapped, &jf)),
        ];
        let line = format!(
            "step {k} t {:.2} s q [{:.3}, {:.3}] rad, {:.4} m: J^ [[{:.1}, {:.1}], [{:.1}, {:.1}]] px/rad, \
             J_fd [[{:.1}, {:.1}], [{:.1}, {:.1}]] px/rad (up-down [[{:.1}, {:.1}], [{:.1}, {:.1}]]); \
             rel error {:.3} (final weights {:.3}); q3 column J^ [{:.0}, {:.0}] px/m, J_fd {}; \
             wrong: {}",
            r.t_ns as f64 * 1e-9,
            r.q[0],
            r.q[1],
            r.q[2],
            jhat[0][0],
            jhat[0][1],
            jhat[1][0],
            jhat[1][1],
            fd[0][0],
            fd[0][1],
            fd[1][0],
            fd[1][1],
            asym[0][0],
            asym[1][0],
            asym[0][1],
            asym[1][1],
            e,
            rel(&jl, &jf),
            jhat[0][2],
            jhat[1][2],
            if with_q3 {
                format!("[{:.0}, {:.0}] px/m", fd[0][2], fd[1][2])
            } else {
                "not measured".to_string()
            },
            wrong
                .iter()
                .map(|(n, v)| format!("{n} {v:.2}"))
                .collect::<Vec<_>>()
                .join(", "),
        );
        for (name, v) in wrong {
            assert!(
                v >= TOLERANCE,
                "seed {seed}: a {name} Jacobian passes the comparison ({v:.3}): {line}"
            );
        }
        say(&mut lines, line);
    }
    SeedResult {
        seed,
        errors,
        lines,
        wall_s: wall.elapsed().as_secs_f64(),
    }
}

/// The seeds measured: the scenario's own and the next [`EXTRA_SEEDS`], or the comma-separated
/// list in `ENDOTWIN_IMAGE_JACOBIAN_SEEDS` (to look at the spread over more seeds).
fn seeds(scenario_seed: u64) -> Vec<u64> {
    match std::env::var("ENDOTWIN_IMAGE_JACOBIAN_SEEDS") {
        Ok(v) if !v.trim().is_empty() => v
            .split(',')
            .map(|x| {
                x.trim()
                    .parse()
                    .expect("ENDOTWIN_IMAGE_JACOBIAN_SEEDS: seeds")
            })
            .collect(),
        _ => (0..=EXTRA_SEEDS).map(|i| scenario_seed + i).collect(),
    }
}

#[test]
fn adapted_image_jacobian_matches_the_twins_finite_differences() {
    let wall = std::time::Instant::now();
    let own = scenario().0.seed;
    let seeds = seeds(own);
    // One thread per seed (each builds its own twin, navigator and replicas).
    let results: Vec<SeedResult> = std::thread::scope(|sc| {
        let handles: Vec<_> = seeds
            .iter()
            .map(|&seed| sc.spawn(move || measure(seed, seed == own)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a seed's measurement panicked"))
            .collect()
    });
    let mut report = Vec::new();
    for r in &results {
        let errs: Vec<String> = r.errors.iter().map(|e| format!("{e:.3}")).collect();
        report.push(format!(
            "seed {}: {} states, relative error {}, mean {:.3}, worst {:.3} ({:.1} s wall)",
            r.seed,
            r.errors.len(),
            errs.join(", "),
            r.mean(),
            r.worst(),
            r.wall_s
        ));
    }
    let n = results.len() as f64;
    let mean = results.iter().map(SeedResult::mean).sum::<f64>() / n;
    let mean_worst = results.iter().map(SeedResult::worst).sum::<f64>() / n;
    let largest = results.iter().map(SeedResult::worst).fold(0.0, f64::max);
    report.push(format!(
        "{} seeds: mean relative error {mean:.3} (limit {MEAN_LIMIT}); worst state per seed: \
         mean {mean_worst:.3}, largest {largest:.3} (limit {PER_SEED_LIMIT}); {} of {} seeds \
         with every state within the goal {TOLERANCE}; {:.1} s wall",
        results.len(),
        results.iter().filter(|r| r.worst() < TOLERANCE).count(),
        results.len(),
        wall.elapsed().as_secs_f64()
    ));
    eprintln!("{}", report.join("\n"));
    let detail = || {
        results
            .iter()
            .flat_map(|r| r.lines.iter().map(move |l| format!("seed {}: {l}", r.seed)))
            .chain(report.iter().cloned())
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert!(
        mean < MEAN_LIMIT,
        "Ĵ(q) is not within {MEAN_LIMIT} of the twin's finite-difference Jacobian on average over \
         the seeds and their states (mean {mean:.3}):\n{}",
        detail()
    );
    for r in &results {
        assert!(
            r.worst() < PER_SEED_LIMIT,
            "seed {}: Ĵ(q) is {:.3} from the twin's finite-difference Jacobian, beyond the \
             per-seed limit {PER_SEED_LIMIT}:\n{}",
            r.seed,
            r.worst(),
            detail()
        );
    }
}
