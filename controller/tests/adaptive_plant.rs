//! Closed-loop tests of the adaptive visual servoing (paper section II.C) on a synthetic
//! plant with a known nonlinear Jacobian (tests/common), at 30 Hz, with the paper's gains
//! (mu_e = 0.01, mu_y = 0.2, Gamma_W^-1 = I, xi = 9).

mod common;

use common::*;
use endotwin_controller::{ControlMethod, Law, NavigatorParams};

fn norm(v: [f64; 2]) -> f64 {
    v[0].hypot(v[1])
}

/// Mean |image flow error| (half-widths/s) over a window of steps.
fn mean_flow(steps: &[endotwin_controller::Step]) -> f64 {
    let v: Vec<f64> = steps
        .iter()
        .filter_map(|s| s.telemetry.image_flow_error)
        .map(norm)
        .collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// A wrong initial Jacobian: the plant's deflection block at q = 0 scaled by 0.6 and rotated
/// by 35 degrees, the insertion column unknown (0).
fn wrong_initial() -> [[f64; 3]; 2] {
    let j = true_jacobian([0.0, 0.0, 0.0]);
    let (c, s) = (35f64.to_radians().cos(), 35f64.to_radians().sin());
    let mut out = [[0.0; 3]; 2];
    for a in 0..2 {
        out[0][a] = 0.6 * (c * j[0][a] - s * j[1][a]);
        out[1][a] = 0.6 * (s * j[0][a] + c * j[1][a]);
    }
    out
}

/// Lumen offsets visited in turn (half-widths), 6 s each, the cycle run twice.
const TARGETS: [[f64; 2]; 4] = [[0.4, -0.3], [-0.3, 0.35], [0.2, 0.5], [-0.45, -0.2]];
const CYCLE: usize = 180;

/// Set-point sequence without insertion: returns the steps.
fn setpoint_run(
    method: ControlMethod,
    gamma_w_inv: f64,
) -> (Vec<endotwin_controller::Step>, f64, f64) {
    let mut p = NavigatorParams {
        method,
        initial_jacobian: Some(wrong_initial()),
        gamma_w_inv,
        ..params()
    };
    p.insertion.max_speed_m_s = 0.0;
    let mut nav = navigator(p);
    let mut plant = Plant::new(TARGETS[0], [0.0, 0.0, 0.0]);
    let w0 = nav.state().image_net.as_ref().unwrap().weight_norm();
    let mut steps = Vec::new();
    for k in 0..2 * TARGETS.len() {
        plant.c = TARGETS[k % TARGETS.len()];
        steps.extend(run(&mut nav, &mut plant, CYCLE));
    }
    let w1 = nav.state().image_net.as_ref().unwrap().weight_norm();
    (steps, w0, w1)
}

/// With `learning_check`, the flow error of the second pass must be below half of the first.
fn check_setpoints(method: ControlMethod, gamma_w_inv: f64, learning_check: bool) {
    let (steps, w0, _w1) = setpoint_run(method, gamma_w_inv);
    let lim = limits();
    assert!(steps.iter().all(|s| s.command.is_finite()
        && lim.admits(&s.command.velocity)
        && s.command.velocity[2] >= 0.0));
    assert!(
        steps.iter().all(|s| s.telemetry.fallback.is_none()),
        "no MPC fallback expected"
    );
    let e = |s: &endotwin_controller::Step| norm(s.telemetry.e_norm.unwrap());
    let cycles = 2 * TARGETS.len();
    let mut flows = Vec::new();
    for k in 0..cycles {
        let c = &steps[k * CYCLE..(k + 1) * CYCLE];
        assert!(e(&c[0]) > 0.3, "cycle {k} starts off-centre");
        // |e_n| < 0.05 (5 % of the half-width) from 3 s after each set-point change.
        let worst = c[90..].iter().map(e).fold(0.0, f64::max);
        assert!(worst < 0.05, "cycle {k}: max |e_n| after 3 s = {worst}");
        // Below 0.005 at the end of each 6 s cycle.
        assert!(
            e(c.last().unwrap()) < 0.005,
            "cycle {k}: final |e_n| = {}",
            e(c.last().unwrap())
        );
        flows.push(mean_flow(&c[1..]));
    }
    // Image flow error: the same set-points in the second pass are reached with a smaller
    // flow error than in the first (the Jacobian was learned): mean over the second pass
    // below 50 % of the first.
    let first: f64 = flows[..TARGETS.len()].iter().sum();
    let second: f64 = flows[TARGETS.len()..].iter().sum();
    eprintln!("{method:?} flow errors per cycle {flows:?}");
    if learning_check {
        assert!(
            first > 0.0 && second < 0.5 * first,
            "flow error first pass {first}, second {second}"
        );
    }
    // Within every cycle the flow error converges: the last second's mean is below 2 % of the
    // cycle's first second.
    for k in 0..cycles {
        let c = &steps[k * CYCLE..(k + 1) * CYCLE];
        let (a, b) = (mean_flow(&c[1..31]), mean_flow(&c[150..]));
        assert!(b < 0.02 * a, "cycle {k}: flow error {a} -> {b}");
    }
    // Weights stay bounded: the norm never exceeds 3x its initial value.
    let w_max = steps
        .iter()
        .map(|s| s.telemetry.weight_norm)
        .fold(0.0, f64::max);
    assert!(
        w_max.is_finite() && w_max < 3.0 * w0,
        "weights {w0}, max {w_max}"
    );
}

// With the paper's Gamma_W^-1 = I (in our normalised units) the weights move slowly (about
// 10 % in 48 s on this plant): e and the flow error still converge in every cycle.
#[test]
fn velocity_law_converges_with_a_wrong_initial_jacobian_paper_gains() {
    check_setpoints(ControlMethod::VelocityLaw, 1.0, false);
}

// With Gamma_W^-1 = 30 I the learning shows: the second pass has less than half the flow error.
#[test]
fn velocity_law_learns_the_jacobian() {
    check_setpoints(ControlMethod::VelocityLaw, 30.0, true);
}

#[test]
fn visual_mpc_converges_and_learns_with_a_wrong_initial_jacobian() {
    check_setpoints(ControlMethod::VisualMpc, 30.0, true);
}

#[test]
fn combined_mpc_without_shape_converges() {
    check_setpoints(ControlMethod::Planning, 1.0, false);
}

#[test]
fn keeps_the_lumen_centred_while_inserting_along_a_curved_lumen() {
    let p = NavigatorParams {
        method: ControlMethod::VisualMpc,
        initial_jacobian: Some(wrong_initial()),
        ..params()
    };
    let mut nav = navigator(p);
    let mut plant = Plant::new([0.3, -0.2], [0.0, 0.0, 0.1]);
    let steps = run(&mut nav, &mut plant, 1800);
    let lim = limits();
    assert!(steps.iter().all(|s| s.command.is_finite()
        && lim.admits(&s.command.velocity)
        && s.command.velocity[2] >= 0.0));
    let e = |s: &endotwin_controller::Step| norm(s.telemetry.e_norm.unwrap());
    let worst = steps[150..].iter().map(e).fold(0.0, f64::max);
    // The lumen's wave drifts the feature at up to 0.09 half-widths/s; |e_n| < 0.05 after 5 s.
    assert!(worst < 0.05, "max |e_n| after 5 s: {worst}");
    // Insertion at >= 80 % of the policy's 1 cm/s over the 60 s on average.
    let inserted = plant.q[2] - 0.1;
    assert!(inserted > 0.8 * 0.01 * 60.0, "inserted {inserted} m");
}

#[test]
fn zero_initial_jacobian_explores_then_converges() {
    // Zero weights (no a-priori model), Gamma_W^-1 = 30 I (the default sigma rule; it leaves
    // J^ 60 % off: see `exploration_ends_with_an_identified_jacobian`).
    // Insertion off: the test is about learning from nothing and centring.
    let mut p = NavigatorParams {
        method: ControlMethod::VisualMpc,
        initial_jacobian: None,
        gamma_w_inv: 30.0,
        ..params()
    };
    p.insertion.max_speed_m_s = 0.0;
    let mut nav = navigator(p);
    let mut plant = Plant::new([0.3, 0.2], [0.0, 0.0, 0.0]);
    let steps = run(&mut nav, &mut plant, 1800);
    assert_eq!(steps[0].telemetry.law, Law::Explore);
    let first_servo = steps
        .iter()
        .position(|s| s.telemetry.law == Law::Mpc)
        .expect("leaves exploration");
    // No insertion while exploring.
    assert!(steps[..first_servo]
        .iter()
        .all(|s| s.command.velocity[2] == 0.0));
    assert!(
        first_servo < 30 * 20,
        "exploration took {} steps",
        first_servo
    );
    // Centred (|e_n| < 0.01) over the last 10 s of 60 s; the flow error converged too.
    let tail = &steps[1500..];
    assert!(
        tail.iter()
            .all(|s| s.telemetry.e_norm.map(norm).unwrap_or(1.0) < 0.01),
        "not converged: {:?}",
        tail.last().unwrap().telemetry.e_norm
    );
    assert!(
        mean_flow(tail) < 0.01 * mean_flow(&steps[..30]),
        "flow error {} -> {}",
        mean_flow(&steps[..30]),
        mean_flow(tail)
    );
}

/// Issue 19 on this plant: what exploration leaves is the Jacobian the servo keeps (a servo at
/// rest moves too little for eq. adaptive to learn more). Zero weights, no insertion; Ĵ's
/// deflection block at the first servo step against the plant's: relative Frobenius error
/// and exploration time. Returns (error, steps explored).
fn explored_jacobian_error(p: NavigatorParams) -> (f64, usize) {
    let mut p = NavigatorParams {
        method: ControlMethod::VisualMpc,
        initial_jacobian: None,
        ..p
    };
    p.insertion.max_speed_m_s = 0.0;
    let mut nav = navigator(p);
    let mut plant = Plant::new([0.3, 0.2], [0.0, 0.0, 0.0]);
    for k in 0..30 * 30 {
        let q = plant.q;
        let s = nav.step_feature(
            endotwin_hal::Stamp::new(plant.t_ns, 0),
            &plant.motors(),
            Some(plant.observe()),
            None,
        );
        if s.telemetry.law == Law::Mpc {
            let (j, t) = (s.telemetry.jacobian_n, true_jacobian(q));
            let d: f64 = (0..2)
                .flat_map(|i| (0..2).map(move |a| (i, a)))
                .map(|(i, a)| (j[i][a] - t[i][a]).powi(2))
                .sum();
            let n: f64 = (0..2)
                .flat_map(|i| (0..2).map(move |a| (i, a)))
                .map(|(i, a)| t[i][a].powi(2))
                .sum();
            return ((d / n).sqrt(), k);
        }
        plant.advance(s.command.velocity, 1.0 / 30.0);
    }
    panic!("still exploring after 30 s");
}

#[test]
fn exploration_ends_with_an_identified_jacobian() {
    // The repair of issue 19 (opt-in): the normalised law at Gamma_W^-1 = 600, exploration
    // until the estimate has converged.
    let (new, new_k) = explored_jacobian_error(NavigatorParams {
        gamma_w_inv: 600.0,
        adapt_law: endotwin_controller::AdaptLaw::Normalised,
        explore_stop: endotwin_controller::ExploreStop::Converged,
        ..params()
    });
    // The default rule: the paper's gradient law at 30, exploration until sigma_min >= 0.15.
    let (old, old_k) = explored_jacobian_error(NavigatorParams {
        gamma_w_inv: 30.0,
        adapt_law: endotwin_controller::AdaptLaw::Gradient,
        explore_stop: endotwin_controller::ExploreStop::Sigma,
        ..params()
    });
    eprintln!(
        "relative error of J^ when the servo starts: converged rule {new:.3} after {new_k} \
         steps, sigma rule {old:.3} after {old_k} steps"
    );
    assert!(new < 0.2, "converged rule: {new}");
    assert!(old > 0.5, "the sigma rule is expected to stop early: {old}");
}

#[test]
fn lost_lumen_stops_the_motors() {
    let p = NavigatorParams {
        initial_jacobian: Some(wrong_initial()),
        ..params()
    };
    let mut nav = navigator(p);
    let mut plant = Plant::new([0.1, 0.0], [0.0, 0.0, 0.1]);
    run(&mut nav, &mut plant, 30);
    plant.c = [-1.5, 0.0];
    let s = nav.step_feature(
        endotwin_hal::Stamp::new(plant.t_ns, 0),
        &plant.motors(),
        Some(plant.observe()),
        None,
    );
    assert_eq!(s.command.velocity, [0.0; 3]);
    assert_eq!(s.telemetry.law, Law::Stop);
    // No new frame but lumen still lost: still stopped.
    let s = nav.step_feature(
        endotwin_hal::Stamp::new(plant.t_ns + 1_000_000, 0),
        &plant.motors(),
        None,
        None,
    );
    assert_eq!(s.command.velocity, [0.0; 3]);
}
