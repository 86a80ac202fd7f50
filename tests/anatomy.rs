//! The benchmark's anatomy generator (`endotwin_sim::anatomy`): every draw stays within its
//! cited ranges and the rigid mesh's bend limit, draws are seeded and vary, and the generated
//! phantoms are closed, consistently oriented tubes open only at the entry.

use std::collections::HashMap;

use endotwin_sim::anatomy::{
    Anatomy, Segment, ANAL_CANAL_LENGTH_M, ANORECTAL_ANGLE_DEG, ASCENDING_LENGTH_M,
    CAECUM_LENGTH_M, DESCENDING_LENGTH_M, DIAMETER_M, FOLD_DEPTH_M, FOLD_SPACING_M,
    MIN_BEND_OVER_RADIUS, MIN_CANAL_STRAIGHT_M, RECTUM_LENGTH_M, SIGMOID_LENGTH_M,
    SIGMOID_REDUNDANCY, SPLENIC_HEIGHT_M, TOTAL_LENGTH_M, TRANSVERSE_LENGTH_M, TRANSVERSE_SAG_M,
};
use endotwin_sim::config::Material;
use endotwin_sim::phantom::Phantom;

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn anatomies_stay_within_their_cited_ranges_and_vary() {
    let mut attempts = 0;
    let mut totals = Vec::new();
    for i in 0..24 {
        let a = Anatomy::generate(7, i).unwrap_or_else(|e| panic!("{e}"));
        attempts += a.attempts;
        let s = &a.shape;
        for (name, v, r) in [
            ("total", s.total_length_m, TOTAL_LENGTH_M),
            ("anal canal", s.anal_canal_length_m, ANAL_CANAL_LENGTH_M),
            (
                "anorectal angle",
                s.anorectal_angle_deg,
                ANORECTAL_ANGLE_DEG,
            ),
            ("rectum", s.rectum_length_m, RECTUM_LENGTH_M),
            ("sigmoid", s.sigmoid_length_m, SIGMOID_LENGTH_M),
            ("redundancy", s.sigmoid_redundancy, SIGMOID_REDUNDANCY),
            ("descending", s.descending_length_m, DESCENDING_LENGTH_M),
            ("transverse", s.transverse_length_m, TRANSVERSE_LENGTH_M),
            ("ascending", s.ascending_length_m, ASCENDING_LENGTH_M),
            ("caecum", s.caecum_length_m, CAECUM_LENGTH_M),
            ("splenic height", s.splenic_height_m, SPLENIC_HEIGHT_M),
            ("sag", s.transverse_sag_m, TRANSVERSE_SAG_M),
            ("fold depth", s.fold_depth_m, FOLD_DEPTH_M),
            ("fold spacing", s.fold_spacing_m, FOLD_SPACING_M),
        ] {
            assert!(
                r.contains(v),
                "anatomy {i}: {name} = {v} outside [{}, {}] ({})",
                r.lo,
                r.hi,
                r.source
            );
        }
        assert!(s.min_bend_over_radius >= MIN_BEND_OVER_RADIUS, "{s:?}");
        assert!(s.turning_turns > 1.0, "a colon turns more than once: {s:?}");
        // The way in: a straight anal canal on the entry axis, long enough for the tip to
        // start in, then the anorectal bend before the rectum (issue 18: within 60-85 mm of
        // the anus on CT colonography), which the measured angle says turns posteriorly.
        assert!(
            s.anal_canal_straight_m >= MIN_CANAL_STRAIGHT_M - 0.002
                && s.anal_canal_straight_m < s.anal_canal_length_m,
            "{s:?}"
        );
        let after = a
            .generator
            .centreline
            .iter()
            .find(|p| p[2] > s.anal_canal_length_m + 0.01)
            .expect("a point past the junction");
        assert!(after[1] < -0.005, "the rectum turns posteriorly: {after:?}");
        // Segments tile the centreline in order with their own diameter and mobility.
        assert_eq!(a.segments.len(), 9);
        assert_eq!(a.segments[0].s_start_m, 0.0);
        for w in a.segments.windows(2) {
            assert_eq!(w[0].s_end_m, w[1].s_start_m);
            assert!(w[0].s_end_m > w[0].s_start_m);
        }
        for g in &a.segments {
            assert!(g.segment.diameter_range().contains(g.diameter_m));
            // The colon's lumen within the distended range at CTC; the canal is narrower.
            if g.segment != Segment::AnalCanal {
                assert!(DIAMETER_M.contains(g.diameter_m), "{g:?}");
            }
            assert!(g.segment.mobility_range().contains(g.mobility_m));
        }
        assert_eq!(a.segment_at(0.01), Segment::AnalCanal);
        assert_eq!(a.segment_at(s.anal_canal_length_m + 0.02), Segment::Rectum);
        assert_eq!(a.segment_at(s.total_length_m - 0.01), Segment::Caecum);
        totals.push(s.total_length_m);
    }
    // Varied: the 24 lengths spread over a good part of the cited range.
    let (lo, hi) = totals
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    assert!(hi - lo > 0.2, "total lengths {lo}..{hi}");
    eprintln!("24 anatomies in {attempts} draws");
    // Deterministic per seed and index, different across them.
    assert_eq!(
        Anatomy::generate(7, 3).unwrap(),
        Anatomy::generate(7, 3).unwrap()
    );
    assert_ne!(
        Anatomy::generate(7, 3).unwrap().shape,
        Anatomy::generate(8, 3).unwrap().shape
    );
}

#[test]
fn generated_phantoms_are_watertight_apart_from_the_entry() {
    for i in 0..6 {
        let a = Anatomy::generate(11, i).unwrap();
        let p = Phantom::generate(&a.generator, "anatomy", Material::Mucosa).unwrap();
        let len = p.centreline.length_m();
        assert!(
            (len - a.shape.total_length_m).abs() < 0.01,
            "{len} vs {}",
            a.shape.total_length_m
        );
        // Every directed edge once; every undirected edge in two triangles with opposite
        // directions (a consistently oriented closed 2-manifold), except the entry ring.
        let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
        for t in &p.mesh.triangles {
            assert!(t[0] != t[1] && t[1] != t[2] && t[0] != t[2]);
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        let mut boundary = Vec::new();
        for (&(u, v), &c) in &directed {
            assert_eq!(c, 1, "edge {u}-{v} used {c} times in one direction");
            if !directed.contains_key(&(v, u)) {
                boundary.push((u, v));
            }
        }
        let nv = a.generator.ring_vertices as usize;
        assert_eq!(boundary.len(), nv, "only the entry ring is open");
        let entry = p.centreline.points[0];
        for (u, _) in boundary {
            let d = dist(p.mesh.vertices[u as usize], entry);
            assert!(
                (d - a.segments[0].diameter_m / 2.0).abs() < 1e-6,
                "boundary vertex {d} m from the entry"
            );
        }
        for (k, tri) in p.mesh.triangles.iter().enumerate() {
            assert!(
                p.mesh.triangle_normal_area(k).1 > 0.0,
                "degenerate triangle {tri:?}"
            );
        }
        // No self-intersection: no wall vertex lies inside the lumen of a part of the tube
        // more than 0.1 m of arc away from its own section (as the built-in phantoms' test).
        let cl = &p.centreline;
        for v in p.mesh.vertices.iter().step_by(11) {
            let (s_v, _) = cl.project(*v);
            for j in (0..cl.points.len()).step_by(3) {
                if (cl.s_m[j] - s_v).abs() > 0.1 {
                    let d = dist(*v, cl.points[j]);
                    assert!(
                        d > cl.radius_m[j],
                        "anatomy {i}: the wall at s = {s_v:.3} m is {d:.4} m from the centreline at s = {:.3} m",
                        cl.s_m[j]
                    );
                }
            }
        }
    }
}

#[test]
fn an_anatomys_mesentery_mobility_sets_its_compliant_colons_tethers() {
    use endotwin_sim::anatomy::MOBILITY_REFERENCE_FORCE_N;
    use endotwin_sim::config::{MESENTERIC_TETHER_N_PER_M2, RETROPERITONEAL_TETHER_N_PER_M2};
    // The reference reproduces the mesenteric estimate: 0.1 m of mobility over 0.4 m.
    assert!((MOBILITY_REFERENCE_FORCE_N / (0.1 * 0.4) - MESENTERIC_TETHER_N_PER_M2).abs() < 1e-9);
    for k in 0..6 {
        let a = Anatomy::generate(11, k).expect("an anatomy");
        let t = a.tissue_segments();
        assert_eq!(t.len(), a.segments.len());
        // The spans tile the centreline from the anal verge to the caecal pole.
        assert_eq!(t[0].s_start_m, 0.0);
        for w in t.windows(2) {
            assert_eq!(w[0].s_end_m, w[1].s_start_m);
        }
        assert!((t.last().unwrap().s_end_m - a.shape.total_length_m).abs() < 0.01);
        for (seg, ts) in a.segments.iter().zip(&t) {
            assert_eq!(ts.label, seg.segment.name());
            let k = ts.tether_stiffness_n_per_m2;
            assert!(k > 0.0 && k <= RETROPERITONEAL_TETHER_N_PER_M2, "{ts:?}");
            // The drawn mobility is what the reference push reaches (unless capped at fused).
            let reach = MOBILITY_REFERENCE_FORCE_N / (k * (ts.s_end_m - ts.s_start_m));
            if k < RETROPERITONEAL_TETHER_N_PER_M2 {
                assert!((reach - seg.mobility_m).abs() < 1e-9 * seg.mobility_m.max(1.0));
            } else {
                assert!(reach >= seg.mobility_m - 1e-12);
            }
            // The mesenteric segments are the mobile ones, the retroperitoneal nearly fixed.
            match seg.segment {
                Segment::Sigmoid | Segment::Transverse => assert!(k < 1000.0, "{ts:?}"),
                Segment::AnalCanal | Segment::Rectum | Segment::Descending | Segment::Ascending => {
                    assert!(k > 1000.0, "{ts:?}")
                }
                _ => {}
            }
        }
    }
}

#[test]
fn an_anatomys_scenario_round_trips_through_toml_with_its_own_phantom_and_start() {
    use endotwin::anatomy_scenario::anatomy_scenario;
    use endotwin::scenario::Scenario;
    use endotwin_sim::config::{PhantomConfig, WallModel};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let a = Anatomy::generate(1, 2).expect("an anatomy");
    let s = anatomy_scenario(&a, &dir, Some(WallModel::Compliant)).expect("its scenario");
    assert_eq!(s.name, "anatomy02");
    assert_eq!(
        s.twin.phantom,
        PhantomConfig::Generated(a.generator.clone())
    );
    assert_eq!(s.twin.tissue.segments, a.tissue_segments());
    // The scope starts in the straight anal canal, short of the anorectal bend.
    let start = s.twin.endoscope.initial_insertion_m;
    assert!(
        start >= 0.0 && start < a.shape.anal_canal_straight_m,
        "{start}"
    );
    // What `endotwin phantom anatomy` writes is a scenario file that loads as the same.
    let back = Scenario::from_toml(&s.to_toml(), std::path::Path::new("anatomy02.toml"))
        .expect("parses back");
    assert_eq!(back, s);
}
