//! Issue 17: a blind push (tip held straight, insertion only) into the living colon with tight
//! flexures (`scenarios/task3-tight.toml`, 25 mm corners) stalls the tip where the sigmoid
//! meets the descending colon and loops the shaft; the FBG-reconstructed shape sees the loop as
//! the true shape does (turning, and the follow-the-leader detector of
//! `controller/src/loops.rs`), and pulling back reduces the loop. In the eased layout
//! (`scenarios/task3-compliant.toml`, bends >= 62 mm) the same straight push follows the lumen.
//!
//! What the run shows (`endotwin blind --scenario scenarios/task3-tight.toml --seeds 1
//! --travel-m 1.2 --withdraw-m 0.4 --trace DIR`): the tip follows the lumen to about 0.64 m
//! along the centreline, the 25 mm corner into the descending colon; from there on it pushes
//! the mobile sigmoid ahead of it (the colon's centreline moves by 0.15-0.3 m) and the extra
//! shaft bows into a loop. The lumen itself turns by 4.43 rad between the anus and 0.643 m, so
//! a shaft that turns by a radian more than that has bowed beyond the lumen's course: the extra
//! turning is the shaft's, not the lumen's.

use std::path::Path;

use endotwin::blind::run_one;
use endotwin::scenario::Scenario;

#[test]
fn a_blind_push_into_the_mobile_sigmoid_stalls_the_tip_and_loops_the_shaft() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let s = Scenario::load(&dir.join("task3-tight.toml")).expect("scenario loads");
    let r = run_one(&s, dir, 1.2, 0.4, 0.02, true).expect("the push runs");
    eprintln!(
        "insertion {:.3} m, progress {:.3} m, low efficiency over {:.0} mm, colon moved {:.0} mm, \
         turning true {:.2} rad fbg {:.2} rad, |writhe| {:.2}, patch force {:.2} N, total {:.2} N",
        r.insertion_m,
        r.progress_m,
        r.low_efficiency_insertion_mm,
        r.max_centreline_displacement_mm,
        r.max_turning_true_rad,
        r.max_turning_fbg_rad,
        r.max_abs_writhe_true,
        r.max_patch_force_n,
        r.max_total_force_n
    );
    // The wheels drove the shaft in (the colon yields instead of jamming it)...
    let a = r.at_push_end.expect("push end");
    assert!(a.insertion_m > 1.2, "insertion {} m", a.insertion_m);
    // ...but the tip stalled at the end of the sigmoid (0.20-0.64 m): efficiency below 0.3 over at least
    // 100 mm of insertion (the loop criterion).
    assert!(a.progress_m < 0.70, "progress {} m", a.progress_m);
    assert!(
        r.loop_formed,
        "low efficiency over {} mm",
        r.low_efficiency_insertion_mm
    );
    // The mobile sigmoid was carried along by the tip.
    assert!(
        r.max_centreline_displacement_mm > 100.0,
        "colon moved {} mm",
        r.max_centreline_displacement_mm
    );
    // The shaft bowed beyond the lumen's own course: a radian more than the lumen's 4.43 rad.
    const LUMEN_TURNING_TO_STALL_RAD: f64 = 4.43;
    assert!(
        r.max_turning_true_rad > LUMEN_TURNING_TO_STALL_RAD + 1.0,
        "true turning {} rad",
        r.max_turning_true_rad
    );
    // The FBG shape follows the true one through the loop.
    let mut worst: f64 = 0.0;
    let mut compared = 0;
    for b in &r.trace {
        if b.turning_fbg_rad.is_finite() {
            worst = worst.max((b.turning_fbg_rad - b.turning_true_rad).abs());
            compared += 1;
        }
    }
    assert!(
        compared > r.trace.len() / 2,
        "{compared} of {} steps had an FBG shape",
        r.trace.len()
    );
    assert!(
        worst < 0.15,
        "FBG turning off the truth by up to {worst} rad"
    );
    // The robot's detector (the follow-the-leader residual of the FBG shape against the wheels'
    // encoder) fires during the push, after the loop formed (no false alarm) and no later than
    // 1 s after the same detector on the true shape (here it fires about 2 s before it: the
    // reconstruction's error adds to the residual). It fires later than the stall itself:
    // while the tip carries the mobile sigmoid ahead of it the shaft still slides along its own
    // path, which no shape sensor can tell from advancing (docs/tissue.md); that lag is
    // printed, not bounded.
    let (fbg, tru) = (
        r.stall_fbg_s.expect("the FBG detector fired"),
        r.stall_ftl_true_s.expect("the true-shape detector fired"),
    );
    let formed = r.loop_formed_s.expect("the loop criterion was met");
    assert!(
        fbg >= formed && fbg <= tru + 1.0,
        "FBG {fbg} s against the true shape's {tru} s (loop formed {formed} s)"
    );
    eprintln!(
        "stall {:?} s, loop formed {:?} s, FBG detection {fbg} s, true-shape detection {tru} s",
        r.stall_true_s, r.loop_formed_s
    );
    assert!(r.max_patch_force_n.is_finite() && r.max_total_force_n.is_finite());
    // Pulling back reduces the loop: the sigmoid shortens back towards rest.
    let b = r.at_withdrawal_end.expect("withdrawal end");
    eprintln!("push end {a:?}\nwithdrawal end {b:?}");
    // The sigmoid reduction manoeuvre: 0.4 m of pull-back lets the mobile sigmoid spring back
    // (its displacement falls by more than a third), straightens the shaft (more than a
    // quarter turn less), and the tip keeps its place along the colon or gains (the
    // "paradoxical advance" endoscopists use: the loop, not the tip, gives up the length).
    assert!(
        b.colon_displacement_m < 0.67 * a.colon_displacement_m,
        "colon displacement {} -> {} m",
        a.colon_displacement_m,
        b.colon_displacement_m
    );
    assert!(
        b.turning_true_rad < a.turning_true_rad - std::f64::consts::FRAC_PI_2,
        "turning {} -> {} rad",
        a.turning_true_rad,
        b.turning_true_rad
    );
    assert!(
        b.progress_m >= a.progress_m - 0.005,
        "progress {} -> {} m",
        a.progress_m,
        b.progress_m
    );
}

/// The same straight push in the eased layout (bends of 62 mm or more) follows the lumen: the
/// colon's flexural rigidity turns the tip along the wall instead of letting it tent the colon
/// into a corner (with a string colon, `tissue.bending_stiffness_n_m2 = 0`, it stalls at 0.48 m).
#[test]
fn a_blind_push_follows_the_eased_sigmoid() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let s = Scenario::load(&dir.join("task3-compliant.toml")).expect("scenario loads");
    let r = run_one(&s, dir, 0.8, 0.0, 0.02, false).expect("the push runs");
    eprintln!(
        "eased: insertion {:.3} m, progress {:.3} m, low efficiency over {:.0} mm, colon moved {:.0} mm",
        r.insertion_m, r.progress_m, r.low_efficiency_insertion_mm, r.max_centreline_displacement_mm
    );
    assert!(r.progress_m > 0.9, "progress {} m", r.progress_m);
    assert!(
        !r.loop_formed,
        "low efficiency over {} mm",
        r.low_efficiency_insertion_mm
    );
}
