//! Issue 17: a phantom laid out from CT-colonography figures (`scenarios/ct-colon.toml`, the mesh
//! from `assets/phantoms/make_ct_colon.py`: lumen radius 12-25 mm, flexures of 12 mm centreline
//! radius, sigmoid limbs 30 mm apart). The mesh imports as a user's scan would, unchanged, with
//! the figures it was built to; on the compliant colon the visual MPC gets the tip through the
//! 12 mm rectosigmoid flexure into the sigmoid without breaking the 5 N limit. How much further
//! the controllers get is measured in `docs/tissue.md` (neither reaches the caecum).

use std::path::Path;

use endotwin::scenario::Scenario;
use endotwin::twin_run::{run_scenario, RunOptions};
use endotwin_controller::Method;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn the_ct_colon_mesh_imports_unchanged_with_its_ct_figures() {
    let ph = root().join("assets/phantoms");
    let r = endotwin::phantom_check::check(
        &ph.join("ct_colon.obj"),
        Some(&ph.join("ct_colon.centreline.csv")),
        1.0,
        0.013,
    )
    .expect("the check runs");
    assert!(r.error.is_none(), "{:?}", r.error);
    assert!(
        r.repairs.is_empty(),
        "a correct mesh is not repaired: {:?}",
        r.repairs
    );
    let c = &r.import.components;
    assert!(c.iter().all(|c| c.flipped == 0 && !c.inverted), "{c:?}");
    // The brief: bends of 12-15 mm radius over a 30 mm window...
    let (bend, s) = r.min_bend_radius_m.expect("bend radius");
    assert!(bend <= 0.015, "tightest bend {bend} m at s = {s} m");
    // ...and a lumen of 12-25 mm radius along the colon (the oval apex of a flexure aside).
    for st in &r.profile {
        assert!(
            (0.0115..=0.0255).contains(&st.mean_radius_m),
            "mean radius {} m at s = {} m",
            st.mean_radius_m,
            st.s_m
        );
    }
    assert_eq!(r.scope_fits, Some(true));
}

#[test]
fn the_visual_mpc_passes_the_12_mm_rectosigmoid_flexure_on_the_compliant_colon() {
    let dir = root().join("scenarios");
    let mut s = Scenario::load(&dir.join("ct-colon.toml")).expect("scenario loads");
    // The flexure's arc ends 0.213 m along the centreline; the first sigmoid limb follows.
    s.goal.progress_m = Some(0.24);
    s.goal.time_limit_s = 60.0;
    let r = run_scenario(
        &s,
        &dir,
        &RunOptions {
            method: Some(Method::VisualMpc),
            ..Default::default()
        },
    )
    .expect("run completes");
    let m = r.metrics;
    // Success means no safety stop: the patch force never held above 5 N for 0.1 s.
    assert!(m.success, "{} ({m:?})", m.reason);
}
