use endotwin_sim::body::ScopeBody;
use endotwin_sim::config::*;
use endotwin_sim::phantom::Phantom;
use endotwin_sim::rng::SimRng;
use endotwin_sim::validate_physics as vp;
#[test]
fn dbg_insert() {
    let phantom = Phantom::builtin(BuiltinPhantom::Task3);
    let mut rng = SimRng::new(1);
    let mut b = ScopeBody::new(&EndoscopeConfig::default(), &TendonConfig::default(), &WheelConfig::default(), &PhysicsConfig::default(), &vp::validation_limits(), &phantom, &mut rng).unwrap();
    let mut cmd = [0.0, 0.0, 0.02];
    for k in 0..2600 {
        if k == 2500 { let t = b.truth(); for c in &t.contacts { println!("C link {} p {:?} f {:.3} pen {:.5}", c.link, c.point_m, c.normal_force_n, c.penetration_m); } for (i,l) in t.links.iter().enumerate() { println!("L {i} {:?}", l.translation.vector); } }
        if k % 10 == 0 {
            let t = b.truth();
            cmd = vp::scripted_command(&t, &phantom, 0.02);
            if k % 1000 == 0 {
                let mut worst = (0.0, 0, 0.0, 0.0);
                for (i, p) in t.links.iter().enumerate() {
                    let v = p.translation.vector;
                    let (s, d) = phantom.centreline.project([v.x, v.y, v.z]);
                    if s > 0.0 && s < phantom.centreline.length_m() {
                        let pen = d + 0.0065 - phantom.centreline.radius_at(s);
                        if pen > worst.0 { worst = (pen, i, s, d); }
                    }
                }
                let cpen = t.contacts.iter().map(|c| c.penetration_m).fold(0.0, f64::max);
                let fsum: f64 = t.contacts.iter().map(|c| c.normal_force_n).sum();
                println!("t {:.1} prog {:.3} ins {:.3} q3 {:.3} maxpen {:.4} worst {:?} cpen {:.4} ncont {} fsum {:.2} cmd {:?} q {:?}", k as f64 * 0.002, t.progress_m, t.insertion_m, t.q[2], t.max_penetration_m, worst, cpen, t.contacts.len(), fsum, cmd, t.q);
            }
        }
        b.step(cmd);
    }
}
