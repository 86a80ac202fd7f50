//! `endotwin depth-eval`'s held-out anatomies (issue 18 item 6): benchmark colons of a seed kept
//! out of VDEN's training, evaluated on their own phantoms and reported apart from the tasks.

use std::path::Path;

use endotwin::depth_eval::{eval_heldout_anatomies, HELDOUT_ANATOMY_SEED};
use endotwin_controller::shading_depth::{ShadingDepth, ShadingParams};

#[test]
fn the_heldout_anatomies_are_rendered_from_their_own_seed_and_reported_apart() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    // Any estimator will do for the plumbing: the classical shading depth needs no model.
    let mut est = ShadingDepth::new(ShadingParams::default()).expect("shading depth");
    let e = eval_heldout_anatomies(&dir, 2, &mut est, 6).expect("evaluated");
    assert_eq!(e.task, "heldout_anatomies");
    assert_eq!(e.frames, 6, "3 views of each of 2 anatomies");
    assert!(!e.phantom_seen_in_training);
    assert!(
        e.phantom.contains(&HELDOUT_ANATOMY_SEED.to_string()),
        "{}",
        e.phantom
    );
    assert!(e.deep_iou > 0.0 && e.deep_iou <= 1.0, "{e:?}");
    assert!(e.abs_rel.is_finite() && e.abs_rel > 0.0, "{e:?}");
}

#[test]
fn vden_training_never_renders_the_heldout_anatomies() {
    // Every anatomy the training script renders names its seed as the call's second argument.
    let script = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/vden/regenerate.sh"),
    )
    .expect("tools/vden/regenerate.sh");
    let seeds: Vec<u64> = script
        .lines()
        .map(str::trim)
        .filter_map(|l| l.strip_prefix("anatomy_set \""))
        .filter_map(|l| l.split_whitespace().nth(1)?.parse().ok())
        .collect();
    assert!(seeds.len() >= 2, "the script's anatomy sets: {seeds:?}");
    assert!(
        !seeds.contains(&HELDOUT_ANATOMY_SEED),
        "training or validation renders the held-out seed: {seeds:?}"
    );
}
