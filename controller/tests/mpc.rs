//! Tests of the MPC (eq. visOpti, section III.C) and of the shape/energy prediction on a canned
//! shape sequence (not the twin).

mod common;

use common::*;
use endotwin_controller::adaptive::{AdaptGains, AdaptLaw, ImageJacobianNet};
use endotwin_controller::mpc::{self, MpcParams, MpcProblem, ShapeTerm};
use endotwin_controller::rbf::RbfBasis;
use endotwin_controller::shape::{ElasticEnergy, ElasticModel, ShapeEstimate};
use endotwin_controller::shape_predict::{ShapePredictor, ShapeProfile};
use endotwin_controller::{FeatureObservation, Law, Method, NavigatorParams};
use endotwin_hal::Stamp;

/// A small deterministic generator (tests only).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / ((1u64 << 53) as f64)
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
}

fn elastic() -> ElasticModel {
    ElasticModel {
        active_bending_stiffness_nm2: 0.01,
        shaft_bending_stiffness_nm2: 0.05,
        torsional_stiffness_nm2: 0.02,
        active_length_m: 0.12,
        sensed_length_m: 1.0,
    }
}

/// The canned shape plant: nodes every 1 cm over 1 m, active part the distal 12 cm with
/// kappa = [3 + 6 q1, 6 q2] 1/m (and a twist 2 q1 rad/m), the shaft a fixed gentle S-bend.
fn shape_at(q: [f64; 3], t_ns: u64) -> ShapeEstimate {
    let s: Vec<f64> = (0..=100).map(|i| i as f64 * 0.01).collect();
    let kappa = s
        .iter()
        .map(|&s| {
            if s >= 0.88 {
                [3.0 + 6.0 * q[0], 6.0 * q[1]]
            } else {
                [2.0 * (std::f64::consts::TAU * s / 0.5).sin(), 0.5]
            }
        })
        .collect();
    let tau = s
        .iter()
        .map(|&s| if s >= 0.88 { 2.0 * q[0] } else { 0.0 })
        .collect();
    ShapeEstimate {
        stamp: Stamp::new(t_ns, 0),
        s_m: s.clone(),
        kappa,
        tau,
        points_m: vec![[0.0; 3]; s.len()],
        active_start: 88,
        energy: ElasticEnergy::default(),
        degraded: false,
    }
}

fn basis() -> RbfBasis {
    let l = limits();
    RbfBasis::new(
        9,
        0.6,
        [l.position_min[0], l.position_min[1]],
        [l.position_max[0], l.position_max[1]],
    )
}

/// Trains a shape predictor on 20 s of the canned sequence with a Lissajous motion of q1, q2
/// (mu_y = 0.2, Gamma^-1 = 30 I: with the paper's I the weights move about 15 % in 20 s);
/// returns it and the shape flow errors per step.
fn trained_predictor() -> (ShapePredictor, Vec<f64>) {
    let vmax = limits().velocity_max;
    let gains = AdaptGains {
        mu_e: 0.01,
        mu_y: 0.2,
        gamma_inv: 30.0,
        leak: 0.0,
        bound: 1e6,
        law: AdaptLaw::Gradient,
    };
    let q0 = [0.0, 0.0, 0.2];
    let p0 = ShapeProfile::from_estimate(&shape_at(q0, 0), &elastic(), 0.01).unwrap();
    let mut sp = ShapePredictor::new(p0, basis(), q0, 0, 1e-2, 0.25);
    let mut errs = Vec::new();
    for k in 1..=600u64 {
        let t = k as f64 / 30.0;
        let q = [0.4 * (1.1 * t).sin(), 0.4 * (0.7 * t).cos() - 0.4, 0.2];
        let t_ns = k * 33_333_333;
        let prof = ShapeProfile::from_estimate(&shape_at(q, t_ns), &elastic(), 0.01).unwrap();
        let ob = sp.observe(prof, q, t_ns, vmax, &gains);
        errs.push(ob.flow_error_norm.unwrap());
    }
    (sp, errs)
}

#[test]
fn shape_flow_prediction_error_converges() {
    let (_, errs) = trained_predictor();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (first, last) = (mean(&errs[..60]), mean(&errs[540..]));
    // The shape flow error's mean over the last 2 s is below 25 % of the first 2 s.
    assert!(
        first > 1.0 && last < 0.25 * first,
        "shape flow error {first} -> {last}"
    );
}

fn image_net(j: [[f64; 3]; 2]) -> ImageJacobianNet {
    ImageJacobianNet::new(basis(), Some(j))
}

#[test]
fn every_solution_satisfies_insertion_and_limits() {
    let l = limits();
    let (sp, _) = trained_predictor();
    let sa = sp.profile.active_vec();
    let mut rng = Lcg(7);
    let params = MpcParams::default();
    let mut solved = 0;
    for case in 0..60 {
        let j = [
            [
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-0.5, 0.5),
            ],
            [
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-0.5, 0.5),
            ],
        ];
        let net = image_net(j);
        // Positions anywhere inside, often close to a limit.
        let mut q = [0.0; 3];
        for (a, qa) in q.iter_mut().enumerate() {
            *qa = match case % 3 {
                0 => rng.range(l.position_min[a], l.position_max[a]),
                1 => l.position_max[a] - rng.range(0.0, 0.02),
                _ => l.position_min[a] + rng.range(0.0, 0.02),
            };
        }
        let p = MpcProblem {
            dt_s: 1.0 / 30.0,
            e_n: [rng.range(-0.9, 0.9), rng.range(-0.9, 0.9)],
            q,
            vmax: l.velocity_max,
            qmin: l.position_min,
            qmax: l.position_max,
            u3_max: if case % 5 == 0 {
                0.0
            } else {
                rng.range(0.0, 1.0)
            },
            u3_ref: 1.0,
            u_prev: [
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(0.0, 1.0),
            ],
            image: &net,
            shape: if case % 2 == 0 {
                Some(ShapeTerm {
                    net: &sp.net,
                    energy: sp.model(),
                    s_a: &sa,
                })
            } else {
                None
            },
        };
        let Ok(sol) = mpc::solve(&p, &params, None, [0.0; 3]) else {
            continue;
        };
        solved += 1;
        assert_eq!(sol.u.len(), params.horizon + 1);
        let mut qk = q;
        for u in &sol.u {
            assert!(u.iter().all(|v| v.is_finite()));
            assert!(
                u[2] >= 0.0 && u[2] <= p.u3_max + 1e-12,
                "qdot_3 >= 0 and <= bound: {u:?}"
            );
            assert!(
                u[0].abs() <= 1.0 && u[1].abs() <= 1.0,
                "speed limits: {u:?}"
            );
            for a in 0..3 {
                qk[a] += l.velocity_max[a] * u[a] * p.dt_s;
                assert!(
                    qk[a] <= l.position_max[a] + 1e-6 && qk[a] >= l.position_min[a] - 1e-6,
                    "case {case}: axis {a} leaves its range: {}",
                    qk[a]
                );
            }
        }
    }
    assert!(solved >= 55, "only {solved} of 60 solved");
}

#[test]
fn zero_lambda_reduces_the_combined_mpc_to_the_visual_mpc() {
    let l = limits();
    let (sp, _) = trained_predictor();
    let sa = sp.profile.active_vec();
    let net = image_net([[0.15, 0.9, 0.1], [0.9, -0.1, -0.05]]);
    let base = MpcProblem {
        dt_s: 1.0 / 30.0,
        e_n: [0.3, -0.25],
        q: [0.1, -0.3, 0.2],
        vmax: l.velocity_max,
        qmin: l.position_min,
        qmax: l.position_max,
        u3_max: 1.0,
        u3_ref: 1.0,
        u_prev: [0.0; 3],
        image: &net,
        shape: None,
    };
    let visual = mpc::solve(&base, &MpcParams::default(), None, [0.0; 3]).unwrap();
    let with_shape = MpcProblem {
        shape: Some(ShapeTerm {
            net: &sp.net,
            energy: sp.model(),
            s_a: &sa,
        }),
        ..base
    };
    let zero = MpcParams {
        lambda_scale: 0.0,
        ..MpcParams::default()
    };
    let combined0 = mpc::solve(&with_shape, &zero, None, [0.0; 3]).unwrap();
    assert_eq!(visual.u, combined0.u);
    assert_eq!(combined0.energy_cost, 0.0);
    // And with the paper's lambda the solution differs (the energy term is active).
    let combined = mpc::solve(&with_shape, &MpcParams::default(), None, [0.0; 3]).unwrap();
    let diff: f64 = combined
        .u
        .iter()
        .zip(&visual.u)
        .map(|(a, b)| (0..3).map(|i| (a[i] - b[i]).abs()).sum::<f64>())
        .sum();
    assert!(diff > 1e-3, "{diff}");
}

#[test]
fn planning_predicts_a_smaller_energy_flow_than_no_planning() {
    let l = limits();
    let (sp, _) = trained_predictor();
    let sa = sp.profile.active_vec();
    let net = image_net([[0.15, 0.9, 0.1], [0.9, -0.1, -0.05]]);
    let mut checked = 0;
    for (e_n, q) in [
        ([0.3, -0.25], [0.1, -0.3, 0.2]),
        ([-0.4, 0.2], [-0.2, 0.1, 0.2]),
        ([0.1, 0.4], [0.3, 0.3, 0.2]),
    ] {
        let p = MpcProblem {
            dt_s: 1.0 / 30.0,
            e_n,
            q,
            vmax: l.velocity_max,
            qmin: l.position_min,
            qmax: l.position_max,
            u3_max: 1.0,
            u3_ref: 1.0,
            u_prev: [0.0; 3],
            image: &net,
            shape: Some(ShapeTerm {
                net: &sp.net,
                energy: sp.model(),
                s_a: &sa,
            }),
        };
        let planning = mpc::solve(&p, &MpcParams::default(), None, [0.0; 3]).unwrap();
        let no_planning = mpc::solve(
            &p,
            &MpcParams {
                lambda_scale: 0.0,
                ..MpcParams::default()
            },
            None,
            [0.0; 3],
        )
        .unwrap();
        assert_eq!(planning.predicted_energy_j.len(), 22);
        assert_eq!(no_planning.predicted_energy_j.len(), 22);
        let (fp, fv) = (planning.energy_flow_j(), no_planning.energy_flow_j());
        assert!(
            fp < fv,
            "e_n {e_n:?}: planning flow {fp} J vs no-planning {fv} J"
        );
        // The weighted energy-flow cost of eq. (combined) is smaller too.
        let w = |s: &mpc::MpcSolution| {
            s.predicted_energy_j
                .windows(2)
                .enumerate()
                .map(|(k, w)| (w[1] - w[0]).powi(2) / 2f64.powi(k as i32 + 1))
                .sum::<f64>()
        };
        assert!(w(&planning) < w(&no_planning));
        checked += 1;
    }
    assert_eq!(checked, 3);
}

fn shape_navigator(
    method: Method,
    extra: impl FnOnce(&mut NavigatorParams),
) -> endotwin_controller::Navigator {
    let mut p = NavigatorParams {
        method,
        initial_jacobian: Some([[0.15, 0.9, 0.1], [0.9, -0.1, -0.05]]),
        ..params()
    };
    extra(&mut p);
    let t0 = std::time::Instant::now();
    let mut nav = navigator(p).with_stopwatch(Box::new(move || t0.elapsed().as_secs_f64()));
    nav.set_elastic_model(elastic());
    nav
}

#[test]
fn navigator_reports_energies_and_shape_flow() {
    let mut nav = shape_navigator(Method::Planning, |_| {});
    let mut plant = Plant::new([0.3, -0.2], [0.0, 0.0, 0.2]);
    let mut last = None;
    for k in 0..60 {
        let shape = shape_at(plant.q, plant.t_ns);
        let s = nav.step_feature(
            Stamp::new(plant.t_ns, 0),
            &plant.motors(),
            Some(plant.observe()),
            Some(&shape),
        );
        assert!(
            s.command.is_finite()
                && limits().admits(&s.command.velocity)
                && s.command.velocity[2] >= 0.0
        );
        if k > 0 {
            let t = &s.telemetry;
            assert_eq!(t.law, Law::Mpc);
            assert!(
                t.energy_measured_j.is_some()
                    && t.energy_predicted_j.is_some()
                    && t.shape_flow_error.is_some()
            );
            assert!(
                t.energy_flow_predicted_j.is_some()
                    && t.mpc_cost.is_some()
                    && t.mpc_iterations > 0
                    && t.solve_time_s.is_some()
            );
            assert!(t.deterministic().solve_time_s.is_none());
        }
        plant.advance(s.command.velocity, 1.0 / 30.0);
        last = Some(s);
    }
    // One-step energy prediction error is small relative to the energy.
    let t = last.unwrap().telemetry;
    let (m, p) = (t.energy_measured_j.unwrap(), t.energy_predicted_j.unwrap());
    assert!((m - p).abs() < 0.05 * m, "measured {m} J, predicted {p} J");
}

#[test]
fn solver_failure_falls_back_to_the_velocity_law() {
    let mut nav = shape_navigator(Method::Planning, |p| p.mpc.solver_max_iter = 1);
    let plant = Plant::new([0.3, -0.2], [0.0, 0.0, 0.2]);
    let obs: FeatureObservation = plant.observe();
    let s = nav.step_feature(Stamp::new(0, 0), &plant.motors(), Some(obs), None);
    assert_eq!(s.telemetry.law, Law::Fallback);
    assert!(
        s.telemetry
            .fallback
            .as_deref()
            .unwrap_or("")
            .contains("clarabel"),
        "{:?}",
        s.telemetry.fallback
    );
    assert!(
        s.command.is_finite()
            && limits().admits(&s.command.velocity)
            && s.command.velocity[2] >= 0.0
    );
    // The fallback command is the velocity law's.
    let mut vl = shape_navigator(Method::VelocityLaw, |_| {});
    let r = vl.step_feature(Stamp::new(0, 0), &plant.motors(), Some(obs), None);
    assert_eq!(r.telemetry.law, Law::VelocityLaw);
    assert_eq!(r.command.velocity, s.command.velocity);
    assert!(s.command.velocity.iter().any(|v| v.abs() > 1e-3));
}

/// A shape sensor that reads the canned plant's shape from a shared cell (the seam of
/// `Navigator::with_shape_sensor`).
struct CannedSensor(std::rc::Rc<std::cell::Cell<[f64; 3]>>);
impl endotwin_controller::ShapeSensor for CannedSensor {
    fn update(&mut self, sample: &endotwin_hal::FbgSample) -> Option<ShapeEstimate> {
        Some(shape_at(self.0.get(), sample.stamp.t_ns))
    }
}

#[test]
fn shape_sensor_seam_feeds_the_planner() {
    let q = std::rc::Rc::new(std::cell::Cell::new([0.0, 0.0, 0.2]));
    let p = NavigatorParams {
        method: Method::Planning,
        initial_jacobian: Some([[0.15, 0.9, 0.1], [0.9, -0.1, -0.05]]),
        ..params()
    };
    let mut nav = endotwin_controller::Navigator::new(p, limits(), Box::new(NoDepth))
        .unwrap()
        .with_shape_sensor(Box::new(CannedSensor(q.clone())), elastic());
    let mut plant = Plant::new([0.3, -0.2], [0.0, 0.0, 0.2]);
    for k in 0..10u64 {
        q.set(plant.q);
        let fbg = endotwin_hal::FbgSample {
            stamp: Stamp::new(plant.t_ns, k),
            n_cores: 4,
            n_gratings: 1,
            wavelength_nm: vec![1550.0; 4],
            valid: vec![true; 4],
        };
        let frame = endotwin_hal::SensorFrame {
            stamp: Stamp::new(plant.t_ns, k),
            camera: None,
            fbg: vec![fbg],
            motors: plant.motors(),
        };
        // No camera: feed the feature through step_feature first, then the FBG through step.
        let _ = nav.step_feature(
            Stamp::new(plant.t_ns, k),
            &plant.motors(),
            Some(plant.observe()),
            None,
        );
        plant.t_ns += 16_666_667;
        let frame = endotwin_hal::SensorFrame {
            stamp: Stamp::new(plant.t_ns, k),
            ..frame
        };
        let s = nav.step(&frame);
        assert!(
            s.telemetry.energy_measured_j.is_some(),
            "step {k}: the sensor was not used"
        );
        assert!(s.command.is_finite() && limits().admits(&s.command.velocity));
        plant.advance(s.command.velocity, 1.0 / 60.0);
    }
}

#[test]
fn faulted_or_non_finite_motors_stop() {
    let mut nav = shape_navigator(Method::Planning, |_| {});
    let plant = Plant::new([0.3, -0.2], [0.0, 0.0, 0.2]);
    let mut m = plant.motors();
    m.faults[2].stalled = true;
    let s = nav.step_feature(Stamp::new(0, 0), &m, Some(plant.observe()), None);
    assert_eq!((s.command.velocity, s.telemetry.law), ([0.0; 3], Law::Stop));
    let mut m = plant.motors();
    m.position[0] = f64::NAN;
    let s = nav.step_feature(
        Stamp::new(33_333_333, 1),
        &m,
        Some(plant.observe()),
        Some(&shape_at([f64::NAN, 0.0, 0.2], 33_333_333)),
    );
    assert_eq!(s.command.velocity, [0.0; 3]);
    // Back to normal: it steers again.
    let s = nav.step_feature(
        Stamp::new(66_666_667, 2),
        &plant.motors(),
        Some(plant.observe()),
        None,
    );
    assert!(s.command.velocity.iter().any(|v| v.abs() > 1e-4) && s.command.is_finite());
}

#[test]
fn closed_loop_planning_uses_less_energy_flow_than_no_planning() {
    // Same plant, same start; the measured energy flow sum |E(t+1) - E(t)| over 20 s.
    // Gamma^-1 = 30 I so the shape Jacobian is learned within the run; the scenarios' MPC
    // damping (scenarios/task*.toml), with which the twin runs.
    let flow = |method: Method| {
        let mut nav = shape_navigator(method, |p| {
            p.gamma_w_inv = 30.0;
            p.mpc.effort_weight = 0.0288;
            p.mpc.smooth_weight = 0.00144;
        });
        let mut plant = Plant::new([0.35, -0.3], [0.0, 0.0, 0.2]);
        let mut prev: Option<f64> = None;
        let mut total = 0.0;
        let mut e_end = 0.0;
        for _ in 0..600 {
            let shape = shape_at(plant.q, plant.t_ns);
            let s = nav.step_feature(
                Stamp::new(plant.t_ns, 0),
                &plant.motors(),
                Some(plant.observe()),
                Some(&shape),
            );
            let e = s.telemetry.energy_measured_j.unwrap();
            if let Some(p) = prev {
                total += (e - p).abs();
            }
            prev = Some(e);
            e_end = s.telemetry.e_norm.map(|v| v[0].hypot(v[1])).unwrap_or(1.0);
            plant.advance(s.command.velocity, 1.0 / 30.0);
        }
        (total, e_end)
    };
    let (fp, ep) = flow(Method::Planning);
    let (fv, ev) = flow(Method::NoPlanning);
    eprintln!("energy flow: planning {fp} J (|e| {ep}), no-planning {fv} J (|e| {ev})");
    // Planning: at least 20 % less energy flow; it pays with a slower centring (the energy
    // term resists deflection), yet both end centred within 5 % of the half-width.
    assert!(fp < 0.8 * fv, "planning {fp} J vs no-planning {fv} J");
    assert!(ep < 0.05 && ev < 0.05, "both centre the lumen: {ep} {ev}");
}

#[test]
fn a_reused_solver_solves_within_tolerance_and_rebuilds_on_a_new_pattern() {
    let l = limits();
    let (sp, _) = trained_predictor();
    let sa = sp.profile.active_vec();
    let net = image_net([[0.15, 0.9, 0.1], [0.9, -0.1, -0.05]]);
    let mut ws = mpc::MpcWorkspace::default();
    let mut rng = Lcg(7);
    // The scenarios' damping (scenarios/task*.toml): the bound on |du| below follows from it.
    let params = MpcParams {
        effort_weight: 0.0288,
        smooth_weight: 0.00144,
        ..MpcParams::default()
    };
    for k in 0..40 {
        let p = MpcProblem {
            dt_s: 1.0 / 30.0,
            e_n: [rng.range(-0.4, 0.4), rng.range(-0.4, 0.4)],
            // From step 20 on, q1's upper limit is within reach of the horizon: its position
            // constraints join A (a new pattern, so a new solver).
            q: [
                if k < 20 {
                    rng.range(-0.5, 0.5)
                } else {
                    rng.range(1.7, 1.8)
                },
                rng.range(-0.5, 0.5),
                0.2,
            ],
            vmax: l.velocity_max,
            qmin: l.position_min,
            qmax: l.position_max,
            u3_max: rng.range(0.2, 1.0),
            u3_ref: 1.0,
            u_prev: [0.0; 3],
            image: &net,
            shape: if k % 2 == 0 {
                Some(ShapeTerm {
                    net: &sp.net,
                    energy: sp.model(),
                    s_a: &sa,
                })
            } else {
                None
            },
        };
        let reused = mpc::solve_with(&mut ws, &p, &params, None, [0.0; 3]).unwrap();
        let fresh = mpc::solve(&p, &params, None, [0.0; 3]).unwrap();
        // Only the equilibration differs, so both are solutions to the solver tolerance (gap
        // 1e-6): the cost agrees to 1e-6 (absolute gap) or 1e-5 relative; the speeds agree to
        // well within sqrt(gap / curvature) along the flattest directions of the cost (the
        // late stages and the active position limits, held only by the 1.44e-3 mm^2 smoothness
        // weight: about 0.03), here to 1e-3.
        let du0 = (0..3)
            .map(|i| (reused.u[0][i] - fresh.u[0][i]).abs())
            .fold(0.0, f64::max);
        let du = reused
            .u
            .iter()
            .zip(&fresh.u)
            .flat_map(|(a, b)| (0..3).map(move |i| (a[i] - b[i]).abs()))
            .fold(0.0, f64::max);
        assert!(du < 1e-3, "step {k}: |du_0| = {du0}, |du| = {du}");
        assert!(
            // 1e-6 of the normalised cost, which is now in mm^2 (x h^2).
            (reused.cost - fresh.cost).abs()
                <= (1e-5 * fresh.cost.abs()).max(1e-6 * params.image_half_width_mm.powi(2)),
            "step {k}: {} vs {}",
            reused.cost,
            fresh.cost
        );
    }
    assert_eq!((ws.builds, ws.reuses), (2, 38), "{ws:?}");
    // A fresh workspace never keeps a solver: the same bits as `solve`.
    let p = MpcProblem {
        dt_s: 1.0 / 30.0,
        e_n: [0.2, -0.1],
        q: [0.0, 0.0, 0.2],
        vmax: l.velocity_max,
        qmin: l.position_min,
        qmax: l.position_max,
        u3_max: 1.0,
        u3_ref: 1.0,
        u_prev: [0.0; 3],
        image: &net,
        shape: None,
    };
    let mut fresh_ws = mpc::MpcWorkspace::fresh();
    for _ in 0..2 {
        assert_eq!(
            mpc::solve_with(&mut fresh_ws, &p, &params, None, [0.0; 3]).unwrap(),
            mpc::solve(&p, &params, None, [0.0; 3]).unwrap()
        );
    }
    assert_eq!((fresh_ws.builds, fresh_ws.reuses), (2, 0));
}

/// The closed loop of the MPC (`mpc::solve_with`, the QP the navigator runs) on a plant equal
/// to its model, e(t+1) = e(t) + J u_0 dt, from a small error: the e-folding time of |e|
/// measured between 10 % and 1 % of its start.
fn measured_servo_time_constant(j: [[f64; 3]; 2], params: &MpcParams) -> f64 {
    let l = limits();
    let net = image_net(j);
    let jm = nalgebra::Matrix2x3::from_row_slice(&[
        j[0][0], j[0][1], j[0][2], j[1][0], j[1][1], j[1][2],
    ]);
    let dt = 1.0 / 30.0;
    let mut ws = mpc::MpcWorkspace::default();
    let (mut e, mut q, mut u_prev) = ([0.02, -0.015], [0.0, 0.0, 0.2], [0.0; 3]);
    let e0 = f64::hypot(e[0], e[1]);
    let (mut t10, mut t1) = (None, None);
    let mut warm: Option<Vec<[f64; 3]>> = None;
    for k in 1..=400 {
        let p = MpcProblem {
            dt_s: dt,
            e_n: e,
            q,
            vmax: l.velocity_max,
            qmin: l.position_min,
            qmax: l.position_max,
            u3_max: 0.0,
            u3_ref: 0.0,
            u_prev,
            image: &net,
            shape: None,
        };
        let sol = mpc::solve_with(&mut ws, &p, params, warm.as_deref(), [0.0; 3]).unwrap();
        let u = sol.u[0];
        let de = jm * nalgebra::Vector3::from(u) * dt;
        e = [e[0] + de[0], e[1] + de[1]];
        for a in 0..3 {
            q[a] += l.velocity_max[a] * u[a] * dt;
        }
        u_prev = u;
        warm = Some(sol.u[1..].to_vec());
        let r = f64::hypot(e[0], e[1]) / e0;
        if t10.is_none() && r < 0.1 {
            t10 = Some(k as f64 * dt);
        }
        if t1.is_none() && r < 0.01 {
            t1 = Some(k as f64 * dt);
            break;
        }
    }
    let (t10, t1) = (t10.expect("reaches 10 %"), t1.expect("reaches 1 %"));
    (t1 - t10) / std::f64::consts::LN_10
}

#[test]
fn the_servo_time_constant_holds_whatever_the_learned_jacobians_size() {
    // The twin's calibrated Jacobian (docs/robot.md) and the same scaled by 1/9 (the size the
    // paper's gradient law had learned when exploration stopped, issue 19) and by 3.
    let j = |s: f64| [[0.0, -3.7 * s, 0.0], [3.4 * s, 0.0, 0.0]];
    let fixed = MpcParams {
        effort_weight: 0.0288,
        smooth_weight: 0.00144,
        ..MpcParams::default()
    };
    let timed = MpcParams {
        servo_time_constant_s: Some(0.2),
        ..fixed.clone()
    };
    let taus: Vec<(f64, f64, f64)> = [1.0 / 9.0, 1.0, 3.0]
        .iter()
        .map(|&s| {
            (
                s,
                measured_servo_time_constant(j(s), &fixed),
                measured_servo_time_constant(j(s), &timed),
            )
        })
        .collect();
    eprintln!("scale, tau fixed damping, tau 0.2 s target: {taus:?}");
    for &(s, _, tau) in &taus {
        // The step quantisation of the 10 % and 1 % crossings: one control period each.
        assert!(
            (tau - 0.2).abs() < 0.2 * 0.1 + 2.0 / 30.0 / std::f64::consts::LN_10,
            "scale {s}: tau {tau} s"
        );
    }
    // The fixed damping's loop speeds up with the learned Jacobian (the cause of the chatter
    // once the Jacobian is identified, issue 19).
    assert!(taus[0].1 > 3.0 * taus[1].1, "fixed damping: {taus:?}");
    // The model's own time constant agrees with the scalar analysis.
    let servo = mpc::ScalarServo::of(&fixed, 1.0 / 30.0);
    let x = servo.multiplier(0.2).unwrap();
    let tau = servo.time_constant(x);
    assert!((tau - 0.2).abs() < 1e-9, "{tau}");
    assert!(servo.multiplier(0.0).is_none());
    let undamped = mpc::ScalarServo {
        effort_weight: 0.0,
        smooth_weight: 0.0,
        ..servo
    };
    assert!(undamped.multiplier(0.2).is_none());
}

/// The dominant pole of one image mode under the MPC's first move (gains of
/// `ScalarServo::gains` at multiplier `x`, designed for the model b = 1) on a plant of gain
/// `plant` (the true Jacobian over the learned one) whose image reaches the controller `delay`
/// control periods late: the state is (e_t, .., e_{t-delay}, v_prev).
fn dominant_pole(
    servo: &mpc::ScalarServo,
    x: f64,
    plant: f64,
    delay: usize,
) -> nalgebra::Complex<f64> {
    let (k_e, k_u) = servo.gains(x).unwrap();
    let n = delay + 2;
    let mut a = nalgebra::DMatrix::<f64>::zeros(n, n);
    a[(0, 0)] = 1.0;
    a[(0, delay)] -= plant * k_e;
    a[(0, n - 1)] += plant * k_u;
    for i in 1..=delay {
        a[(i, i - 1)] = 1.0;
    }
    a[(n - 1, delay)] -= k_e;
    a[(n - 1, n - 1)] += k_u;
    a.complex_eigenvalues()
        .iter()
        .copied()
        .max_by(|p, q| p.norm().total_cmp(&q.norm()))
        .unwrap()
}

#[test]
fn the_scenarios_servo_time_constant_is_damped_under_latency_and_a_wrong_jacobian() {
    // scenarios/task*.toml: tau = 0.2 s with the first build's weights' ratio, 30 Hz.
    let params = MpcParams {
        effort_weight: 0.0288,
        smooth_weight: 0.00144,
        ..MpcParams::default()
    };
    let servo = mpc::ScalarServo::of(&params, 1.0 / 30.0);
    let x = servo.multiplier(0.2).unwrap();
    for plant in [0.8, 1.0, 1.25] {
        // One frame late: the dominant pole stays real (no oscillation) and inside the unit
        // circle.
        let p = dominant_pole(&servo, x, plant, 1);
        assert!(
            p.norm() < 0.9 && p.im.abs() < 1e-9,
            "plant {plant}, one frame: {p}"
        );
        // Two frames late: damping ratio at least 0.7.
        let p = dominant_pole(&servo, x, plant, 2);
        let (s, w) = (-p.norm().ln(), p.im.atan2(p.re).abs());
        let zeta = s / s.hypot(w);
        assert!(
            p.norm() < 0.9 && zeta >= 0.7,
            "plant {plant}, two frames: {p}, zeta {zeta}"
        );
    }
    // The paper's cost with regularisation only, one frame late: on the unit circle (the
    // chatter), and the fixed damping with the identified Jacobian: a 3.7 Hz oscillation.
    let reg = mpc::ScalarServo::of(&MpcParams::default(), 1.0 / 30.0);
    let h2b2 = 1.44 * (3.55f64 / 30.0).powi(2);
    let p = dominant_pole(&reg, 1.0 / h2b2, 1.0, 1);
    assert!(
        p.norm() > 0.99 && p.im.abs() > 0.5,
        "regularisation only: {p}"
    );
    let p = dominant_pole(&servo, 1.0 / h2b2, 1.0, 1);
    assert!(p.im.atan2(p.re).abs() > 0.5, "fixed damping: {p}");
}
