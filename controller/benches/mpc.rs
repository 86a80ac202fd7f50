//! MPC solve time per step at Phi = 20 (the paper's horizon), one core, printed as JSON.
//!
//! `cargo bench -p endotwin-controller --bench mpc` (release). A closed loop of 300 steps at
//! 30 Hz on a synthetic plant: each step solves the MPC warm-started from the previous
//! solution shifted by one stage, and applies its first speed. Reported: wall time per step
//! (all QPs of the step), interior-point iterations and QPs per step, for the visual MPC
//! (lambda = 0) and the combined MPC (planning, with the shape term). As in the navigator, the
//! clarabel solver is kept between steps (`mpc::MpcWorkspace`); `BENCH_REUSE=0` builds a new
//! one for every QP.

use std::time::Instant;

use endotwin_controller::adaptive::{AdaptGains, AdaptLaw, ImageJacobianNet};
use endotwin_controller::mpc::{self, MpcParams, MpcProblem, ShapeTerm};
use endotwin_controller::rbf::RbfBasis;
use endotwin_controller::shape::{ElasticEnergy, ElasticModel, ShapeEstimate};
use endotwin_controller::shape_predict::{ShapePredictor, ShapeProfile};
use endotwin_hal::Stamp;

fn shape_at(q: [f64; 3]) -> ShapeEstimate {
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
        stamp: Stamp::default(),
        s_m: s.clone(),
        kappa,
        tau,
        points_m: vec![[0.0; 3]; s.len()],
        active_start: 88,
        energy: ElasticEnergy::default(),
        degraded: false,
    }
}

fn stats(mut v: Vec<f64>) -> serde_json::Value {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n as f64;
    serde_json::json!({ "mean_ms": mean * 1e3, "median_ms": v[n / 2] * 1e3, "p95_ms": v[(n * 95) / 100] * 1e3, "max_ms": v[n - 1] * 1e3 })
}

fn run(planning: bool, steps: usize) -> serde_json::Value {
    let vmax = [1.0, 1.0, 0.02];
    let (qmin, qmax) = ([-2.0, -2.0, 0.0], [2.0, 2.0, 1.0]);
    let basis = RbfBasis::new(9, 0.6, [-2.0, -2.0], [2.0, 2.0]);
    let net = ImageJacobianNet::new(basis.clone(), Some([[0.15, 0.9, 0.1], [0.9, -0.1, -0.05]]));
    let el = ElasticModel {
        active_bending_stiffness_nm2: 0.01,
        shaft_bending_stiffness_nm2: 0.05,
        torsional_stiffness_nm2: 0.02,
        active_length_m: 0.12,
        sensed_length_m: 1.0,
    };
    let gains = AdaptGains {
        mu_e: 0.01,
        mu_y: 0.2,
        gamma_inv: 30.0,
        leak: 0.0,
        bound: 1e6,
        law: AdaptLaw::Gradient,
    };
    let mut q = [0.0, 0.0, 0.2];
    let mut sp = ShapePredictor::new(
        ShapeProfile::from_estimate(&shape_at(q), &el, 0.01).unwrap(),
        basis,
        q,
        0,
        1e-2,
        0.25,
    );
    for k in 1..=300u64 {
        let t = k as f64 / 30.0;
        let qq = [0.4 * (1.1 * t).sin(), 0.4 * (0.7 * t).cos() - 0.4, 0.2];
        sp.observe(
            ShapeProfile::from_estimate(&shape_at(qq), &el, 0.01).unwrap(),
            qq,
            k * 33_333_333,
            vmax,
            &gains,
        );
    }
    let env = |k: &str| std::env::var(k).ok();
    let d = MpcParams::default();
    let params = MpcParams {
        lambda_scale: if planning { 1.0 } else { 0.0 },
        sqp_iters: env("BENCH_SQP")
            .and_then(|v| v.parse().ok())
            .unwrap_or(d.sqp_iters),
        sqp_tol: env("BENCH_SQP_TOL")
            .and_then(|v| v.parse().ok())
            .unwrap_or(d.sqp_tol),
        solver_tol: env("BENCH_TOL")
            .and_then(|v| v.parse().ok())
            .unwrap_or(d.solver_tol),
        solver_equilibrate: env("BENCH_EQ")
            .map(|v| v != "0")
            .unwrap_or(d.solver_equilibrate),
        ..d
    };
    let mut e = [0.4, -0.3];
    let mut warm: Vec<[f64; 3]> = Vec::new();
    let mut times = Vec::with_capacity(steps);
    let mut iters = 0u64;
    let mut qps = 0u64;
    let mut failures = 0;
    let mut u_prev = [0.0; 3];
    let reuse = env("BENCH_REUSE").map(|v| v != "0").unwrap_or(true);
    let mut ws = if reuse {
        mpc::MpcWorkspace::default()
    } else {
        mpc::MpcWorkspace::fresh()
    };
    for _ in 0..steps {
        let sa = sp.profile.active_vec();
        let p = MpcProblem {
            dt_s: 1.0 / 30.0,
            e_n: e,
            q,
            vmax,
            qmin,
            qmax,
            u3_max: 1.0,
            u3_ref: 1.0,
            u_prev,
            image: &net,
            shape: Some(ShapeTerm {
                net: &sp.net,
                energy: sp.model(),
                s_a: &sa,
            }),
        };
        let t0 = Instant::now();
        let res = mpc::solve_with(
            &mut ws,
            &p,
            &params,
            if warm.is_empty() { None } else { Some(&warm) },
            [0.0; 3],
        );
        times.push(t0.elapsed().as_secs_f64());
        let u = match res {
            Ok(sol) => {
                iters += sol.iterations as u64;
                qps += sol.qps as u64;
                warm = sol.u[1..].to_vec();
                sol.u[0]
            }
            Err(_) => {
                failures += 1;
                warm.clear();
                [0.0; 3]
            }
        };
        let j = net.jacobian([q[0], q[1]]);
        for i in 0..2 {
            e[i] += (j[(i, 0)] * u[0] + j[(i, 1)] * u[1] + j[(i, 2)] * u[2]) / 30.0;
        }
        for a in 0..3 {
            q[a] += vmax[a] * u[a] / 30.0;
        }
        u_prev = u;
        // The lumen drifts so the problem never becomes trivial.
        e[0] += 0.002 * (q[2] * 40.0).sin();
    }
    serde_json::json!({
        "method": if planning { "planning" } else { "no-planning (visual MPC)" },
        "horizon": params.horizon,
        "sqp_iters": params.sqp_iters,
        "sqp_tol": params.sqp_tol,
        "solver_tol": params.solver_tol,
        "solver_equilibrate": params.solver_equilibrate,
        "solver_reuse": reuse,
        "solver_builds": ws.builds,
        "steps": steps,
        "solve_time_per_step": stats(times),
        "iterations_per_step": iters as f64 / steps as f64,
        "qps_per_step": qps as f64 / steps as f64,
        "failures": failures,
    })
}

fn main() {
    let out = serde_json::json!({
        "bench": "mpc",
        "threads": 1,
        "goal_ms": 2.0,
        "results": [run(false, 300), run(true, 300)],
    });
    println!("{}", serde_json::to_string_pretty(&out).unwrap());
}
