//! Physics tests of the twin's body and phantoms: determinism, broken meshes, the validation
//! checks (the static ones and the 50 s simulated Task 3 insertion: about 4 s and 9 s in the
//! debug profile, 2 s and 7 s in release).

use std::path::PathBuf;

use endotwin_sim::body::ScopeBody;
use endotwin_sim::config::{
    BuiltinPhantom, EndoscopeConfig, PhantomConfig, PhysicsConfig, TendonConfig, WheelConfig,
};
use endotwin_sim::mesh_io;
use endotwin_sim::phantom::{Phantom, PhantomError};
use endotwin_sim::rng::SimRng;
use endotwin_sim::validate_physics as vp;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("endotwin-physics-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn body(seed: u64) -> (ScopeBody, Phantom) {
    let phantom = Phantom::builtin(BuiltinPhantom::Task3);
    let mut rng = SimRng::new(seed);
    let b = ScopeBody::new(
        &EndoscopeConfig::default(),
        &TendonConfig::default(),
        &WheelConfig::default(),
        &PhysicsConfig::default(),
        &vp::validation_limits(),
        &phantom,
        &mut rng,
    )
    .unwrap();
    (b, phantom)
}

fn trajectory_bytes(seed: u64, steps: usize) -> Vec<u8> {
    let (mut b, phantom) = body(seed);
    let mut out = Vec::new();
    let mut cmd = [0.0, 0.0, 0.02];
    for k in 0..steps {
        if k % 10 == 0 {
            let t = b.truth();
            cmd = vp::scripted_command(&t, &phantom, 0.02);
            cmd[0] += 0.5;
            for p in &t.links {
                for v in p.translation.vector.iter().chain(p.rotation.coords.iter()) {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        b.step(cmd);
    }
    out
}

#[test]
fn same_seed_gives_byte_identical_link_trajectories() {
    let a = trajectory_bytes(3, 400);
    let b = trajectory_bytes(3, 400);
    assert!(!a.is_empty());
    assert_eq!(a, b);
}

#[test]
fn insertion_moves_the_tip_and_truth_is_filled() {
    let (mut b, phantom) = body(1);
    let t0 = b.truth();
    assert_eq!(t0.links.len(), 26);
    assert_eq!(t0.strain.len(), 25);
    assert!((t0.insertion_m - 0.15).abs() < 1e-4, "{}", t0.insertion_m);
    assert!((t0.progress_m - 0.15).abs() < 2e-3, "{}", t0.progress_m);
    // 1 s of physics steps.
    for _ in 0..(1.0 / PhysicsConfig::default().dt_s).round() as usize {
        b.step([0.0, 0.0, 0.02]);
    }
    let t1 = b.truth();
    // 1 s at 20 mm/s after the 20 ms motor lag.
    assert!(
        (t1.insertion_m - 0.15 - 0.0196).abs() < 2e-3,
        "{}",
        t1.insertion_m
    );
    assert!((t1.q[2] - 0.15 - 0.0196).abs() < 1e-3, "{}", t1.q[2]);
    assert!(t1.progress_m > t0.progress_m + 0.015);
    assert!(t1.max_penetration_m < 1e-3);
    let _ = phantom;
}

#[test]
fn tendon_bends_the_tip() {
    let (mut b, _) = body(1);
    // 0.6 s of physics steps.
    for _ in 0..(0.6 / PhysicsConfig::default().dt_s).round() as usize {
        b.step([1.0, 0.0, 0.0]);
    }
    let t = b.truth();
    let q1 = t.q[0];
    assert!(q1 > 0.2, "{q1}");
    // Curvature about d1 in the active section, of the sign of q1.
    let k_tip = t.strain.last().unwrap().kappa[0];
    assert!(k_tip > 1.0, "{k_tip}");
    assert!(t.bending_energy_j > 0.0);
}

#[test]
fn wheels_slip_under_high_resistance() {
    // A blocked scope: the phantom's end cap is 0.2 m past the entry.
    let cfg = endotwin_sim::config::GeneratorConfig {
        centreline: vec![[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.0, 0.2]],
        ..Default::default()
    };
    let phantom =
        Phantom::generate(&cfg, "short", endotwin_sim::config::Material::Silicone).unwrap();
    let mut rng = SimRng::new(1);
    let mut b = ScopeBody::new(
        &EndoscopeConfig::default(),
        &TendonConfig::default(),
        &WheelConfig {
            normal_force_n: 1.0,
            friction_coefficient: 0.5,
            ..WheelConfig::default()
        },
        &PhysicsConfig::default(),
        &vp::validation_limits(),
        &phantom,
        &mut rng,
    )
    .unwrap();
    // 4 s of physics steps.
    for _ in 0..(4.0 / PhysicsConfig::default().dt_s).round() as usize {
        b.step([0.0, 0.0, 0.04]);
    }
    let t = b.truth();
    assert!(
        t.q[2] - t.insertion_m > 0.05,
        "encoder {} true {}",
        t.q[2],
        t.insertion_m
    );
    assert!(t.insertion_m < 0.2 + 0.01);
    assert!(t.max_penetration_m < 1e-3, "{}", t.max_penetration_m);
}

#[test]
fn export_and_reimport_obj_stl() {
    let p = Phantom::builtin(BuiltinPhantom::Task1);
    let obj = tmp("task1.obj");
    let csv = tmp("task1.csv");
    p.write_obj(&obj).unwrap();
    p.write_centreline_csv(&csv).unwrap();
    let cfg = PhantomConfig::Mesh {
        path: obj.clone(),
        centreline: Some(csv.clone()),
        scale: 1.0,
    };
    let q = Phantom::from_config(&cfg, std::path::Path::new("/")).unwrap();
    assert_eq!(q.mesh.triangles.len(), p.mesh.triangles.len());
    assert!(q.repairs.is_empty(), "{:?}", q.repairs);
    assert!((q.centreline.length_m() - p.centreline.length_m()).abs() < 1e-6);
    // Extracted centreline (no CSV): length within 5 %.
    let r = Phantom::from_mesh_file(&obj, None, 1.0).unwrap();
    let rel = (r.centreline.length_m() - p.centreline.length_m()).abs() / p.centreline.length_m();
    assert!(
        rel < 0.05,
        "{} vs {}",
        r.centreline.length_m(),
        p.centreline.length_m()
    );
    // Binary STL round trip (welds the triangle soup back).
    let stl = tmp("task1.stl");
    mesh_io::write_stl_binary(&p.mesh, &stl).unwrap();
    let s = Phantom::from_mesh_file(&stl, Some(&csv), 1.0).unwrap();
    assert_eq!(s.mesh.triangles.len(), p.mesh.triangles.len());
    assert_eq!(s.mesh.vertices.len(), p.mesh.vertices.len());
}

fn write(name: &str, text: &str) -> PathBuf {
    let f = tmp(name);
    std::fs::write(&f, text).unwrap();
    f
}

#[test]
fn broken_meshes_give_clear_errors_or_stated_repairs() {
    // Missing file.
    let e = Phantom::from_mesh_file(&tmp("nope.obj"), None, 1.0).unwrap_err();
    assert!(
        matches!(e, PhantomError::Io { .. }) && e.to_string().contains("nope.obj"),
        "{e}"
    );
    // A face with two vertices.
    let f = write("twovert.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n");
    let e = Phantom::from_mesh_file(&f, None, 1.0).unwrap_err();
    assert!(
        e.to_string().contains("line 4") && e.to_string().contains("2 vertices"),
        "{e}"
    );
    // Index out of range.
    let f = write("badidx.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n");
    assert!(Phantom::from_mesh_file(&f, None, 1.0)
        .unwrap_err()
        .to_string()
        .contains("out of range"));
    // ASCII STL facet with 4 vertices.
    let f = write("quad.stl", "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid x\n");
    assert!(Phantom::from_mesh_file(&f, None, 1.0)
        .unwrap_err()
        .to_string()
        .contains("4 vertices"));

    let p = Phantom::builtin(BuiltinPhantom::Task1);
    let csv = tmp("t1.csv");
    p.write_centreline_csv(&csv).unwrap();
    // Zero-area faces: dropped, stated.
    let mut m = p.mesh.clone();
    m.triangles.push([0, 0, 1]);
    m.vertices.push(m.vertices[0]);
    let last = (m.vertices.len() - 1) as u32;
    m.triangles.push([0, 1, last]); // collinear after welding -> zero area
    let f = tmp("zero.obj");
    mesh_io::write_obj(&m, &f, "zero").unwrap();
    let q = Phantom::from_mesh_file(&f, Some(&csv), 1.0).unwrap();
    assert!(
        q.repairs.iter().any(|r| r.contains("zero-area")),
        "{:?}",
        q.repairs
    );
    // Inverted normals: flipped back, stated.
    let mut m = p.mesh.clone();
    for t in &mut m.triangles {
        t.swap(1, 2);
    }
    let f = tmp("inverted.obj");
    mesh_io::write_obj(&m, &f, "inv").unwrap();
    let q = Phantom::from_mesh_file(&f, Some(&csv), 1.0).unwrap();
    assert!(
        q.repairs.iter().any(|r| r.contains("inverted normals")),
        "{:?}",
        q.repairs
    );
    assert_eq!(q.mesh.triangles, p.mesh.triangles);
    // Open seam: remove a strip of triangles along the tube.
    let mut m = p.mesh.clone();
    m.triangles = m
        .triangles
        .iter()
        .enumerate()
        .filter(|(i, _)| i % 80 != 0 || *i > m.triangles.len() / 2)
        .map(|(_, t)| *t)
        .collect();
    let f = tmp("seam.obj");
    mesh_io::write_obj(&m, &f, "seam").unwrap();
    let e = Phantom::from_mesh_file(&f, Some(&csv), 1.0).unwrap_err();
    assert!(e.to_string().contains("open seam"), "{e}");
    // Unknown format.
    let f = write("x.ply", "ply\n");
    assert!(Phantom::from_mesh_file(&f, None, 1.0)
        .unwrap_err()
        .to_string()
        .contains("unknown mesh format"));
}

fn static_checks() -> Vec<vp::Check> {
    vec![
        vp::check_cantilever_small(),
        vp::check_cantilever_large(),
        vp::check_torsion(),
        vp::check_tendon_arc(),
        vp::check_gravity_sag(),
    ]
}

/// Each check's tolerance, as `validate physics` states it (3 % against the elastica and for
/// the gravity sag, 2 % for the closed-form references).
fn tolerance(c: &vp::Check) -> f64 {
    if c.name.contains("elastica") || c.name.contains("sag") {
        0.03
    } else {
        0.02
    }
}

/// The static checks give finite figures, their verdict follows from the relative error
/// recomputed here from the measured and reference values, and they discriminate: the same
/// measurement against a wrong reference (one off by three tolerances either way, or the
/// classic slip of a factor 2, e.g. PL^3/3EI taken for PL^3/6EI) is rejected.
#[test]
fn static_checks_reject_a_wrong_reference() {
    let verdict = |measured: f64, reference: f64, tol: f64| {
        (measured - reference).abs() / reference.abs() <= tol
    };
    for c in static_checks() {
        assert!(
            c.measured.is_finite() && c.expected.is_finite() && c.rel_error.is_finite(),
            "{c:?}"
        );
        assert!(
            c.expected != 0.0 && c.measured != 0.0,
            "a zero reference or measurement cannot be checked: {c:?}"
        );
        let tol = tolerance(&c);
        let rel = (c.measured - c.expected).abs() / c.expected.abs();
        assert!(
            (rel - c.rel_error).abs() <= 1e-12 * rel.max(1.0),
            "{}: reported error {} vs recomputed {rel}",
            c.name,
            c.rel_error
        );
        assert_eq!(c.pass, verdict(c.measured, c.expected, tol), "{c:?}");
        for wrong in [1.0 + 3.0 * tol, 1.0 - 3.0 * tol, 2.0, 0.5] {
            assert!(
                !verdict(c.measured, c.expected * wrong, tol),
                "{}: a reference off by x{wrong} would pass ({c:?})",
                c.name
            );
        }
    }
}

/// The acceptance test of the static checks (default chain, default solver settings).
#[test]
fn static_validation_checks_pass() {
    for c in static_checks() {
        assert!(c.pass, "{c:?}");
    }
}

/// The 1 m Task 3 insertion (25 000 steps of 2 ms).
#[test]
fn task3_insertion_check_passes() {
    for c in vp::check_insertion() {
        assert!(c.pass, "{c:?}");
    }
}

/// Prints the full validation and a 10 s benchmark as JSON (run with `-- --ignored --nocapture`).
#[test]
#[ignore]
fn physics_report() {
    let checks = vp::run();
    println!("CHECKS {}", serde_json::to_string_pretty(&checks).unwrap());
    let bench = vp::bench_physics(10.0);
    println!("BENCH {}", serde_json::to_string_pretty(&bench).unwrap());
}

/// The patient's position sets gravity in the anatomical frame, and the free tip sags along it:
/// a straight 0.15 m of scope just past the entry of Task 1 (a 25 mm lumen) settles toward the
/// wall that is down, whichever it is.
#[test]
fn the_patients_position_sets_where_the_tip_sags() {
    use endotwin_sim::config::{PatientPosition, STANDARD_GRAVITY_M_S2};
    let phantom = Phantom::builtin(BuiltinPhantom::Task1);
    for (pos, axis, sign) in [
        (PatientPosition::Supine, 1, -1.0),
        (PatientPosition::Prone, 1, 1.0),
        (PatientPosition::LeftLateral, 0, -1.0),
        (PatientPosition::RightLateral, 0, 1.0),
    ] {
        let g = pos.gravity_m_s2();
        assert_eq!(g[axis], sign * STANDARD_GRAVITY_M_S2, "{pos:?}");
        assert_eq!(g.iter().filter(|v| **v != 0.0).count(), 1, "{pos:?}");
        let physics = PhysicsConfig {
            patient_position: Some(pos),
            // Ignored once the position is set.
            gravity_m_s2: [0.0, 0.0, 100.0],
            ..Default::default()
        };
        assert_eq!(physics.gravity(), g);
        let mut b = ScopeBody::new(
            &EndoscopeConfig::default(),
            &TendonConfig::default(),
            &WheelConfig::default(),
            &physics,
            &vp::validation_limits(),
            &phantom,
            &mut SimRng::new(1),
        )
        .unwrap();
        for _ in 0..500 {
            b.step([0.0; 3]);
        }
        let tip = b.truth().camera.translation.vector;
        let other = 1 - axis;
        assert!(
            sign * tip[axis] > 0.005 && tip[other].abs() < 0.5 * tip[axis].abs(),
            "{pos:?}: tip at {tip:?} after 1 s"
        );
    }
}
