//! `endotwin run --rrd`: a short twin run writes a rerun recording that reads back (with the
//! rerun crate's own decoder) with the DESIGN.md entity layout, both timelines and a blueprint
//! (depth maps with every `record::DEPTH_EVERY`-th frame);
//! a failed run's recording is complete and readable too.

use std::path::{Path, PathBuf};

use endotwin::record::{inspect, RrdSummary};
use endotwin::scenario::Scenario;
use endotwin::twin_run::{run_scenario, RunOptions};

fn scenarios() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"))
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("endotwin-recording-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn run_recorded(
    advance_m: f64,
    time_limit_s: f64,
    file: &Path,
) -> (endotwin::twin_run::RunResult, RrdSummary) {
    let mut s = Scenario::load(&scenarios().join("task1.toml")).expect("scenario loads");
    s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + advance_m);
    s.goal.time_limit_s = time_limit_s;
    let r = run_scenario(
        &s,
        scenarios(),
        &RunOptions {
            rrd: Some(file.to_path_buf()),
            ..Default::default()
        },
    )
    .expect("run completes");
    let summary = inspect(file).expect("the recording reads back");
    (r, summary)
}

const ENTITIES: &[&str] = &[
    "/world",
    "/world/phantom",
    "/world/phantom/centreline",
    "/world/scope/truth",
    "/world/scope/fbg",
    "/world/scope/contacts",
    "/world/camera",
    "/world/camera/image",
    "/world/camera/depth/truth",
    "/world/camera/depth/vden",
    "/world/camera/roi/current",
    "/world/camera/roi/centroid",
    "/world/camera/roi/feature",
    "/world/camera/roi/desired",
    "/world/camera/roi/desired/y_d",
    "/plots/e_px",
    "/plots/e_norm",
    "/plots/energy/truth",
    "/plots/energy/fbg",
    "/plots/q/deflection",
    "/plots/q/insertion",
    "/plots/qdot/deflection",
    "/plots/qdot/insertion",
    "/plots/command/deflection",
    "/plots/command/insertion",
    "/plots/contact/force_n",
    "/plots/contact/penetration_mm",
    "/plots/progress_m",
    "/events",
];

#[test]
fn short_run_records_the_layout_and_both_timelines() {
    let file = tmp("short.rrd");
    // 20 mm of advance: a few simulated seconds (exploration, then insertion at 10 mm/s).
    let (r, rrd) = run_recorded(0.02, 20.0, &file);
    assert!(
        r.metrics.success,
        "the short run reaches its goal: {}",
        r.metrics.reason
    );
    for e in ENTITIES {
        assert!(
            rrd.entities.contains_key(*e),
            "entity {e} missing; found {:?}",
            rrd.entities.keys().collect::<Vec<_>>()
        );
    }
    for t in ["sim_time", "frame"] {
        assert!(
            rrd.timelines.contains(t),
            "timeline {t} missing; found {:?}",
            rrd.timelines
        );
    }
    assert!(
        !rrd.timelines.contains("log_time"),
        "no wall-clock timeline in a recording: {:?}",
        rrd.timelines
    );
    assert!(rrd.blueprint, "the blueprint is in the file and activated");
    assert_eq!(rrd.application_id.as_deref(), Some("endotwin"));
    // One image, one true depth, one motor sample per step (the loop runs at the camera rate).
    let steps = r.metrics.steps as usize;
    assert!(steps > 30, "a few seconds of simulated time: {steps} steps");
    assert_eq!(
        rrd.entities["/world/camera/image"], steps,
        "one image per step"
    );
    // The depth maps with every DEPTH_EVERY-th image (the first one included).
    let every = endotwin::record::DEPTH_EVERY as usize;
    assert_eq!(
        rrd.entities["/world/camera/depth/truth"],
        steps.div_ceil(every),
        "one true depth map per {every} steps"
    );
    let est = rrd.entities["/world/camera/depth/vden"];
    assert!(
        // (+ 1: the static `depth_source` property row logged on the same entity.)
        est > 0 && est <= steps.div_ceil(every) + 1,
        "at most one estimated depth map per {every} steps: {est}"
    );
    // (+ 1: the series' static style row.)
    assert_eq!(
        rrd.entities["/plots/q/insertion"],
        steps + 1,
        "one encoder sample per step"
    );
    assert_eq!(rrd.entities["/world/scope/truth"], steps);
    let st = r.recording.expect("recording figures");
    assert_eq!(st.steps as usize, steps);
    assert_eq!(st.bytes, std::fs::metadata(&file).unwrap().len());
    let _ = std::fs::remove_file(&file);
}

#[test]
fn a_failed_run_leaves_a_complete_recording() {
    let file = tmp("failed.rrd");
    // Half a simulated second: the time limit ends the run long before the goal.
    let (r, rrd) = run_recorded(0.5, 0.5, &file);
    assert!(!r.metrics.success);
    assert!(
        rrd.entities.contains_key("/events"),
        "the outcome is logged"
    );
    assert!(rrd.entities.contains_key("/world/camera/image"));
    assert_eq!(
        rrd.entities["/world/camera/image"], r.metrics.steps as usize,
        "every step up to the failure is in the file"
    );
    assert_eq!(
        rrd.entities["/plots/q/insertion"],
        r.metrics.steps as usize + 1,
        "every step (and the static style row)"
    );
    let _ = std::fs::remove_file(&file);
}

/// `endotwin view`: an unreadable file, no display, or a viewer that fails is a non-zero exit
/// with what to do; the web viewer needs no display; without a GPU the native viewer gets the
/// software `gl` renderer. A stand-in `rerun` on PATH (reporting the SDK's version) records
/// the arguments it was started with.
#[cfg(unix)]
#[test]
fn view_says_what_to_do_and_exits_non_zero_when_it_cannot_show_the_recording() {
    use std::os::unix::fs::PermissionsExt;
    use std::process::Command;
    let bin = env!("CARGO_BIN_EXE_endotwin");
    let dir = tmp("view");
    std::fs::create_dir_all(&dir).unwrap();
    let missing = Command::new(bin)
        .args(["view"])
        .arg(dir.join("nope.rrd"))
        .output()
        .unwrap();
    assert_eq!(
        missing.status.code(),
        Some(2),
        "a missing recording: {}",
        String::from_utf8_lossy(&missing.stderr)
    );
    // A small real recording.
    let file = dir.join("small.rrd");
    let setup = endotwin::record::RecordingSetup {
        name: "view test".into(),
        with_truth: false,
        depth_source: "shading".into(),
        intrinsics: endotwin_hal::CameraIntrinsics::equidistant(32, 32, 2.4),
        centred_error: 0.15,
        fibre_base: nalgebra::Isometry3::identity(),
        jpeg_quality: 85,
        depth_every: endotwin::record::DEPTH_EVERY,
    };
    endotwin::record::Recorder::create(&file, setup)
        .unwrap()
        .finish("done")
        .unwrap();
    let fake = dir.join("bin");
    std::fs::create_dir_all(&fake).unwrap();
    let args = dir.join("args");
    let script = format!(
        "#!/bin/sh\nif [ \"$1\" = --version ]; then echo 'rerun-cli {} (test stand-in)'; exit 0; fi\necho \"$@\" > '{}'\nexit ${{FAKE_EXIT:-0}}\n",
        endotwin::record::sdk_version(),
        args.display()
    );
    std::fs::write(fake.join("rerun"), script).unwrap();
    std::fs::set_permissions(fake.join("rerun"), std::fs::Permissions::from_mode(0o755)).unwrap();
    let path = format!("{}:/usr/bin:/bin", fake.display());
    let run = |extra: &[&str], display: Option<&str>, exit: &str| {
        let mut c = Command::new(bin);
        c.arg("view")
            .arg(&file)
            .args(extra)
            .env("PATH", &path)
            .env("FAKE_EXIT", exit)
            .env_remove("WAYLAND_DISPLAY");
        match display {
            Some(d) => c.env("DISPLAY", d),
            None => c.env_remove("DISPLAY"),
        };
        let _ = std::fs::remove_file(&args);
        let o = c.output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
            std::fs::read_to_string(&args).unwrap_or_default(),
        )
    };
    if cfg!(target_os = "linux") {
        let (code, err, started) = run(&[], None, "0");
        assert_eq!(code, Some(1), "no display: {err}");
        assert!(
            err.contains("--web") && started.is_empty(),
            "says to use the web viewer and starts nothing: {err}"
        );
    }
    let (code, err, started) = run(&["--web"], None, "0");
    assert_eq!(code, Some(0), "{err}");
    assert!(
        started.contains("--web-viewer") && started.contains("small.rrd"),
        "{started}"
    );
    let (code, err, started) = run(&[], Some(":99"), "0");
    assert_eq!(code, Some(0), "{err}");
    if !Path::new("/dev/dri").exists() {
        assert!(
            started.contains("--renderer gl"),
            "no GPU: the software renderer: {started}"
        );
    }
    let (code, err, _) = run(&["--renderer", "vulkan"], Some(":99"), "3");
    assert_eq!(code, Some(2), "the viewer failed: {err}");
    assert!(
        err.contains("--renderer gl") && err.contains("--web"),
        "names the renderers to pick: {err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
