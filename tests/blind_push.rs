//! Issue 17: a blind push (tip held straight, insertion only) into the compliant Task 3 colon
//! stalls the tip in the mobile sigmoid and loops the shaft, the FBG-reconstructed shape sees
//! the loop as the true shape does (turning, and the follow-the-leader detector of
//! `controller/src/loops.rs`), and pulling back reduces the loop.
//!
//! What the run shows (`endotwin blind --scenario scenarios/task3-compliant.toml --seeds 1
//! --travel-m 1.2 --withdraw-m 0.4 --trace DIR`): the tip follows the lumen to about 0.48 m along the centreline,
//! where the sigmoid turns towards the descending colon; from there on it pushes the mobile
//! sigmoid ahead of it (the colon's centreline moves by 0.15-0.3 m) and the extra shaft bows
//! into a loop. The lumen itself turns by 105 degrees (1.82 rad) between the anus and 0.48 m,
//! so a shaft that turns by more than that plus a U-turn (pi) has looped: the extra turning
//! is the shaft's, not the lumen's.

use std::path::Path;

use endotwin::blind::run_one;
use endotwin::scenario::Scenario;

#[test]
fn a_blind_push_into_the_mobile_sigmoid_stalls_the_tip_and_loops_the_shaft() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let s = Scenario::load(&dir.join("task3-compliant.toml")).expect("scenario loads");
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
    // ...but the tip stalled in the sigmoid (0.22-0.64 m): efficiency below 0.3 over at least
    // 100 mm of insertion (the loop criterion).
    assert!(a.progress_m < 0.64, "progress {} m", a.progress_m);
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
    // The shaft turned back on itself: a U-turn beyond the lumen's own 1.82 rad.
    const LUMEN_TURNING_TO_STALL_RAD: f64 = 1.82;
    assert!(
        r.max_turning_true_rad > LUMEN_TURNING_TO_STALL_RAD + std::f64::consts::PI,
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
    // encoder) fires during the push, within 1 s of the same detector on the true shape. It
    // fires later than the stall itself: while the tip carries the mobile sigmoid ahead of it
    // the shaft still slides along its own path, which no shape sensor can tell from advancing
    // (docs/tissue.md); the lag is printed, not bounded.
    let (fbg, tru) = (
        r.stall_fbg_s.expect("the FBG detector fired"),
        r.stall_ftl_true_s.expect("the true-shape detector fired"),
    );
    assert!(
        (fbg - tru).abs() <= 1.0,
        "FBG {fbg} s against the true shape's {tru} s"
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
