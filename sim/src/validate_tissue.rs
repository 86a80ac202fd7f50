//! `endotwin validate tissue`: the compliant colon ([`crate::tissue`]) against analytic
//! answers.
//!
//! * Local indentation: a probe pressed slowly into the wall of a colon whose centreline is
//!   held (tethers 1e9 N/m^2) meets the configured law F = k delta (within 5 %), and the wall's
//!   local yield follows the indentation.
//! * A tethered segment: a lateral load on one node of a long uniform chain (tether k per node,
//!   neighbour links k_c = T / h) settles at the analytic displacement of the infinite spring
//!   chain, u_j = u_0 lambda^|j| with k_c lambda^2 - (k + 2 k_c) lambda + k_c = 0 and
//!   u_0 = F / (k + 2 k_c (1 - lambda)) (within 5 %, at the load and 5 nodes away).
//! * A tethered beam (the default flexural rigidity EI and tension T, below wrinkling): a lateral load P on one
//!   node of a long uniform colon settles at the displacement of an infinite tensioned beam on
//!   an elastic foundation, EI w_xxxx - T w_xx + k w = P delta(x), whose solution by Fourier
//!   transform is w(x) = (P / pi) int_0^inf cos(xi x) / (EI xi^4 + T xi^2 + k) dxi (within
//!   5 %, at the load and 0.1 m away): this checks the discretisation as well as the solver.
//! * Energy: over a load-unload cycle of a probe on the mobile colon (wall and tethers in
//!   series) the probe does non-negative work (the wall returns no more than it got), and the
//!   colon ends at rest with its energy back near zero.

use crate::config::{GeneratorConfig, Material, TissueConfig, WallModel};
use crate::phantom::Phantom;
use crate::tissue::Colon;
use crate::validate_physics::Check;

/// A straight generated colon along +z, `length_m` long, radius 25 mm, no folds.
pub fn straight_phantom(length_m: f64) -> Option<Phantom> {
    let g = GeneratorConfig {
        centreline: vec![
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.5 * length_m],
            [0.0, 0.0, length_m],
        ],
        radius_m: 0.025,
        ring_vertices: 24,
        ..Default::default()
    };
    Phantom::generate(&g, "straight", Material::Mucosa).ok()
}

fn compliant(tether_n_per_m2: f64) -> TissueConfig {
    TissueConfig {
        model: WallModel::Compliant,
        tether_stiffness_n_per_m2: tether_n_per_m2,
        ..Default::default()
    }
}

/// Settles a 1 N lateral load on the middle node of a straight uniform colon of `length_m`:
/// the node displacements along the load, the node spacing and the loaded node.
fn settle_point_load(cfg: &TissueConfig, length_m: f64) -> Option<(Vec<f64>, f64, usize)> {
    let p = straight_phantom(length_m)?;
    let dt = 0.002;
    let mut colon = Colon::new(&p.centreline, cfg, dt).ok()?;
    let h = length_m / (colon.nodes() - 1) as f64;
    let mid = (colon.nodes() - 1) / 2;
    for _ in 0..5000 {
        colon.apply_load(h * mid as f64, [1.0, 0.0, 0.0]);
        colon.step();
    }
    Some((colon.displacements().iter().map(|u| u[0]).collect(), h, mid))
}

/// Displacement at distance `x` of an infinite tensioned beam on an elastic foundation under a
/// unit point load: (1 / pi) int_0^inf cos(xi x) / (EI xi^4 + T xi^2 + k) dxi, by Simpson's rule
/// on a grid fine against both the integrand's decay and the cosine.
fn beam_on_foundation(ei: f64, t: f64, k: f64, x: f64) -> f64 {
    let f = |xi: f64| (xi * x).cos() / (ei * xi.powi(4) + t * xi * xi + k);
    // Past the characteristic wavenumber the integrand falls as xi^-4 (xi^-2 for a string):
    // integrate far beyond it.
    let xi_c = if ei > 0.0 {
        (k / ei).powf(0.25)
    } else {
        (k / t.max(1e-12)).sqrt()
    };
    let xi_max = 400.0 * xi_c.max(1.0);
    let n = 400_000usize;
    let d = xi_max / n as f64;
    let mut sum = f(0.0) + f(xi_max);
    for i in 1..n {
        sum += f(d * i as f64) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    sum * d / 3.0 / std::f64::consts::PI
}

/// The default colon (bending and tension) on a mobile tether under a 1 N lateral load, kept
/// below wrinkling (a high gas pressure: the linear beam's solution): (measured, analytic)
/// displacement at the load and 0.1 m away.
fn tethered_beam() -> Option<([f64; 2], [f64; 2])> {
    let cfg = TissueConfig {
        insufflation_pressure_pa: 1e9,
        ..compliant(crate::config::MESENTERIC_TETHER_N_PER_M2)
    };
    let length = 2.4;
    let (u, h, mid) = settle_point_load(&cfg, length)?;
    let off = (0.1 / h).round() as usize;
    let x = off as f64 * h;
    let (ei, t, k) = (
        cfg.bending_stiffness_n_m2,
        cfg.chain_tension_n,
        cfg.tether_stiffness_n_per_m2,
    );
    Some((
        [u[mid], u[mid + off]],
        [
            beam_on_foundation(ei, t, k, 0.0),
            beam_on_foundation(ei, t, k, x),
        ],
    ))
}

/// Probe pressed radially into the wall at s = 0.3 m of a held colon: (force at 2 mm, yield).
fn indentation(cfg: &TissueConfig) -> Option<(f64, f64, f64)> {
    let p = straight_phantom(0.6)?;
    let dt = 0.002;
    let mut colon = Colon::new(&p.centreline, cfg, dt).ok()?;
    let r_probe = 0.0065;
    let target = 0.002;
    let speed = 0.002; // m/s: slow, so the damping term is 0.2 % of the elastic one
    let (mut f_at, mut y_at, mut best_gap) = (f64::NAN, f64::NAN, f64::INFINITY);
    let mut prev_depth: Option<f64> = None;
    // The probe's axis starts 1 mm inside the free surface and moves out along +x.
    let start = 0.025 - r_probe - 0.001;
    let steps = ((target + 0.001) / speed / dt).round() as usize;
    for k in 0..=steps {
        let x = start + speed * dt * k as f64;
        if let Some(c) = colon.contact([x, 0.0, 0.3], r_probe, None) {
            let rate = prev_depth.map(|d| (c.depth_m - d) / dt).unwrap_or(0.0);
            prev_depth = Some(c.depth_m);
            let f = colon.normal_force(c.s_m, c.depth_m, rate);
            colon.apply_reaction(&c, [f * c.normal[0], f * c.normal[1], f * c.normal[2]], f);
            colon.step();
            if (c.depth_m - target).abs() < best_gap {
                best_gap = (c.depth_m - target).abs();
                f_at = f;
                let (j, b) = ((0.3 / cfg.node_spacing_m).round() as usize, c.bin);
                y_at = colon.wall_yield_m(j, b);
            }
        } else {
            colon.step();
        }
    }
    Some((f_at, y_at, target))
}

/// A lateral load on the middle node of a 1.2 m uniform chain, settled: (u_0, u_5) measured and
/// the analytic values.
fn tethered_chain() -> Option<([f64; 2], [f64; 2])> {
    // A string: tension only (the spring-chain solution has no bending).
    let cfg = TissueConfig {
        bending_stiffness_n_m2: 0.0,
        ..compliant(100.0)
    };
    let load = 1.0;
    let (u, h, mid) = settle_point_load(&cfg, 1.2)?;
    let k = cfg.tether_stiffness_n_per_m2 * h;
    let kc = cfg.chain_tension_n / h;
    let b = k + 2.0 * kc;
    let lambda = (b - (b * b - 4.0 * kc * kc).sqrt()) / (2.0 * kc);
    let u0 = load / (k + 2.0 * kc * (1.0 - lambda));
    Some(([u[mid], u[mid + 5]], [u0, u0 * lambda.powi(5)]))
}

/// Load-unload cycle of a probe on the mobile colon: (work done by the probe, largest energy
/// stored on the way, energy left after the cycle and 5 s of rest).
fn energy_cycle() -> Option<(f64, f64, f64)> {
    let p = straight_phantom(0.8)?;
    let cfg = compliant(crate::config::MESENTERIC_TETHER_N_PER_M2);
    let dt = 0.002;
    let mut colon = Colon::new(&p.centreline, &cfg, dt).ok()?;
    let r_probe = 0.0065;
    let amplitude = 0.03; // 30 mm: the probe drives the colon sideways, not only the wall
    let period = 2.0;
    let steps = (period / dt).round() as usize;
    let x0 = 0.025 - r_probe - 0.001;
    let mut work = 0.0;
    let mut max_stored: f64 = 0.0;
    let mut prev: Option<(f64, f64)> = None; // (probe x, force along x)
    let mut prev_depth: Option<f64> = None;
    for k in 0..=steps {
        let phase = k as f64 / steps as f64;
        let x = x0 + amplitude * 0.5 * (1.0 - (std::f64::consts::TAU * phase).cos());
        let mut fx = 0.0;
        if let Some(c) = colon.contact([x, 0.0, 0.4], r_probe, None) {
            let rate = prev_depth.map(|d| (c.depth_m - d) / dt).unwrap_or(0.0);
            prev_depth = Some(c.depth_m);
            let f = colon.normal_force(c.s_m, c.depth_m, rate);
            fx = f * c.normal[0];
            colon.apply_reaction(&c, [f * c.normal[0], f * c.normal[1], f * c.normal[2]], f);
        } else {
            prev_depth = None;
        }
        // Trapezoidal work of the probe on the wall (the constitutive law's energy balance).
        if let Some((px, pf)) = prev {
            work += 0.5 * (pf + fx) * (x - px);
        }
        prev = Some((x, fx));
        colon.step();
        max_stored = max_stored.max(colon.truth().stored_energy_j);
    }
    for _ in 0..(5.0 / dt) as usize {
        colon.step();
    }
    Some((work, max_stored, colon.truth().stored_energy_j))
}

/// Runs every check.
pub fn run() -> Vec<Check> {
    let mut out = Vec::new();
    let cfg = compliant(1.0e9);
    match indentation(&cfg) {
        Some((f, y, d)) => {
            out.push(Check::rel(
                "wall indentation 2 mm: force [N] (law k delta)",
                f,
                cfg.wall_stiffness_n_per_m * d,
                0.05,
            ));
            out.push(Check::rel(
                "wall indentation 2 mm: local yield of the wall [m]",
                y,
                d,
                0.05,
            ));
        }
        None => out.push(Check::at_least(
            "wall indentation: model built (1 = yes)",
            0.0,
            1.0,
        )),
    }
    match tethered_chain() {
        Some((m, e)) => {
            out.push(Check::rel(
                "tethered chain, 1 N lateral: displacement at the load [m]",
                m[0],
                e[0],
                0.05,
            ));
            out.push(Check::rel(
                "tethered chain, 1 N lateral: displacement 5 nodes away [m]",
                m[1],
                e[1],
                0.05,
            ));
        }
        None => out.push(Check::at_least(
            "tethered chain: model built (1 = yes)",
            0.0,
            1.0,
        )),
    }
    match tethered_beam() {
        Some((m, e)) => {
            out.push(Check::rel(
                "tethered beam (EI, T), 1 N lateral: displacement at the load [m]",
                m[0],
                e[0],
                0.05,
            ));
            out.push(Check::rel(
                "tethered beam (EI, T), 1 N lateral: displacement 0.1 m away [m]",
                m[1],
                e[1],
                0.05,
            ));
        }
        None => out.push(Check::at_least(
            "tethered beam: model built (1 = yes)",
            0.0,
            1.0,
        )),
    }
    match energy_cycle() {
        Some((w, max_e, end_e)) => {
            // The probe's work over the cycle must not be negative: a wall that gave back more
            // than it took would be a source of energy. Tolerance 0.1 % of the energy stored.
            out.push(Check::at_least(
                "load-unload cycle: probe work / peak stored energy",
                w / max_e.max(1e-12),
                -1e-3,
            ));
            out.push(Check::at_most(
                "load-unload cycle: energy left after 5 s rest / peak",
                end_e / max_e.max(1e-12),
                0.01,
            ));
        }
        None => out.push(Check::at_least(
            "energy cycle: model built (1 = yes)",
            0.0,
            1.0,
        )),
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_tissue_check_passes() {
        for c in run() {
            eprintln!(
                "{:<66} measured {:>12.6e} expected {:>12.6e} rel {:>8.3} %",
                c.name,
                c.measured,
                c.expected,
                c.rel_error * 100.0
            );
            assert!(
                c.pass,
                "{} measured {} expected {} ({:.2} %)",
                c.name,
                c.measured,
                c.expected,
                c.rel_error * 100.0
            );
        }
    }

    /// The scripted insertion of `validate physics` (steering along the centreline, 20 mm/s)
    /// into Task 3 with its compliant, mobile colon: the state stays finite, the tip advances and
    /// the colon moves. Prints the figures (no timing is asserted).
    #[test]
    fn scripted_insertion_into_the_compliant_task3() {
        use crate::body::ScopeBody;
        use crate::config::{
            BuiltinPhantom, EndoscopeConfig, PhysicsConfig, TendonConfig, TissueSegment,
            WheelConfig,
        };
        use crate::validate_physics::{scripted_command, validation_limits};
        let phantom = Phantom::builtin(BuiltinPhantom::Task3);
        let seg = |label: &str, a: f64, b: f64, k: f64| TissueSegment {
            label: label.into(),
            s_start_m: a,
            s_end_m: b,
            tether_stiffness_n_per_m2: k,
            wall_stiffness_n_per_m: None,
        };
        let tissue = TissueConfig {
            segments: vec![
                seg("rectum", 0.0, 0.22, 1e4),
                seg("sigmoid", 0.22, 0.64, 100.0),
                seg("descending", 0.64, 0.92, 1e4),
            ],
            ..compliant(1e4)
        };
        let physics = PhysicsConfig::default();
        let mut rng = crate::rng::SimRng::new(1);
        let mut body = ScopeBody::new_with_tissue(
            &EndoscopeConfig::default(),
            &TendonConfig::default(),
            &WheelConfig::default(),
            &physics,
            &validation_limits(),
            &phantom,
            Some(&tissue),
            &mut rng,
        )
        .unwrap();
        let steps = (0.3 / 0.02 / physics.dt_s) as usize;
        let mut cmd = [0.0, 0.0, 0.02];
        let (mut fmax, mut moved): (f64, f64) = (0.0, 0.0);
        let wall = std::time::Instant::now();
        for k in 0..steps {
            if k % 10 == 0 {
                let t = body.truth();
                cmd = scripted_command(&t, &phantom, 0.02);
                fmax = fmax.max(t.max_contact_force_n());
                moved = moved.max(t.tissue.as_ref().unwrap().max_centreline_displacement_m);
            }
            body.step(cmd);
        }
        let t = body.truth();
        eprintln!(
            "compliant task3, 0.3 m at 20 mm/s: progress {:.3} m, insertion {:.3} m, largest patch force {:.2} N, colon moved {:.1} mm, tether {:.2} N, {:.2} ms per physics step",
            t.progress_m, t.insertion_m, fmax, moved * 1e3, t.tissue.as_ref().unwrap().max_tether_force_n, wall.elapsed().as_secs_f64() * 1e3 / steps as f64
        );
        // The rigid phantom on the same insertion, for the cost comparison printed above.
        let mut rigid = ScopeBody::new(
            &EndoscopeConfig::default(),
            &TendonConfig::default(),
            &WheelConfig::default(),
            &physics,
            &validation_limits(),
            &phantom,
            &mut crate::rng::SimRng::new(1),
        )
        .unwrap();
        let wall_r = std::time::Instant::now();
        for k in 0..steps {
            if k % 10 == 0 {
                cmd = scripted_command(&rigid.truth(), &phantom, 0.02);
            }
            rigid.step(cmd);
        }
        eprintln!(
            "rigid task3, same insertion: progress {:.3} m, {:.2} ms per physics step",
            rigid.truth().progress_m,
            wall_r.elapsed().as_secs_f64() * 1e3 / steps as f64
        );
        assert!(t
            .links
            .iter()
            .all(|p| p.translation.vector.iter().all(|v| v.is_finite())));
        assert!(t.progress_m > 0.3, "{}", t.progress_m);
        assert!(moved > 0.0);
    }
}
