//! End-to-end `experiment` on shortened goals (so the suite stays within CI time): every
//! controller drives a shortened run on Task 1 and on a generated anatomy, every output is
//! written and consistent, and the results are byte-identical with one and two jobs.

use std::path::{Path, PathBuf};

use endotwin::experiment::{run, Controller, ExperimentOptions, CSV_HEADER};

fn scenarios() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios")).to_path_buf()
}

fn out_dir(tag: &str) -> PathBuf {
    let out =
        std::env::temp_dir().join(format!("endotwin-experiment-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    out
}

#[test]
fn each_controller_drives_a_shortened_run_and_every_output_is_written() {
    let out = out_dir("all");
    let opts = ExperimentOptions {
        tasks: vec![1],
        anatomies: 1,
        trials: 1,
        jobs: 2,
        controllers: Controller::ALL.to_vec(),
        scenario_dir: scenarios(),
        out: out.clone(),
        goal_advance_m: Some(0.03),
        time_limit_s: Some(30.0),
        // The anatomy on the living colon, as the benchmark runs them: its 3 cm goal is through
        // the anorectal bend, which a rigid wall holds like a vice (visual-mpc stops at 8.5 N
        // there on anatomy 0).
        anatomy_tissue: Some(endotwin_sim::config::WallModel::Compliant),
        progress: false,
        ..Default::default()
    };
    let report = run(&opts).expect("the experiment runs");
    assert_eq!(report.trials.len(), 2 * Controller::ALL.len());
    for t in &report.trials {
        assert!(
            t.error.is_none(),
            "{} {}: {:?}",
            t.case,
            t.controller,
            t.error
        );
        // The paper's two MPCs must reach a 3 cm goal; the baselines run and write everything,
        // but may fail (a finding of the benchmark, not of this test).
        if !t.metrics.success {
            assert!(
                !matches!(t.controller.as_str(), "planning" | "visual-mpc"),
                "{} {} trial {}: {}",
                t.case,
                t.controller,
                t.trial,
                t.metrics.reason
            );
            eprintln!(
                "{} {} trial {} failed: {}",
                t.case, t.controller, t.trial, t.metrics.reason
            );
            assert!(t.series.is_some() && t.metrics.steps > 0);
            continue;
        }
        assert!(
            t.metrics.t_in_s > 1.0 && t.metrics.t_in_s < 30.0,
            "T_in {}",
            t.metrics.t_in_s
        );
        assert!(t.metrics.l_et_mm > 25.0, "L_et {}", t.metrics.l_et_mm);
        let s = t.series.as_ref().expect("the trace's series");
        assert_eq!(s.t_s.len() as u64, t.metrics.steps);
        assert!(s.bending_j.iter().all(|v| v.is_finite()));
        let c = &t.clinical;
        assert!(
            c.reached_goal && c.caecal_intubation.is_none(),
            "a shortened goal is no caecal intubation"
        );
        assert!(
            c.insertion_efficiency > 0.2 && c.insertion_efficiency < 1.5,
            "efficiency {}",
            c.insertion_efficiency
        );
        assert!(c.elastic_energy_mean_j > 0.0 && c.peak_force_n >= 0.0);
        assert_eq!(t.insertion, "optimised", "the scenarios' insertion mode");
    }
    // Every controller of a case saw the same randomised scenario; the anatomy is labelled.
    assert_eq!(
        report.trials[0].randomisation,
        report.trials[1].randomisation
    );
    let anat: Vec<_> = report
        .trials
        .iter()
        .filter(|t| t.anatomy.is_some())
        .collect();
    assert_eq!(anat.len(), Controller::ALL.len());
    assert!(anat
        .iter()
        .all(|t| t.case == "anatomy00" && t.task.is_none()));
    assert_eq!(
        report.cells.len(),
        Controller::ALL.len(),
        "Table I cells for task 1 only"
    );
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(
        table.contains("| 1 | planning | 1/1 |") && table.contains("| 1 | visual-mpc | 1/1 |"),
        "{table}"
    );
    assert!(
        table.contains("125 ± 11") && table.contains("shortened goal"),
        "{table}"
    );
    assert!(
        table.contains("## Benchmark: controllers over the randomised anatomies"),
        "{table}"
    );
    assert!(table.contains("insertion `optimised`, E_s = "), "{table}");
    assert!(
        table.contains("| success | visual-mpc | planning | 1 |"),
        "{table}"
    );
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 1 + report.trials.len());
    assert_eq!(lines[0], CSV_HEADER);
    assert!(
        lines[1].starts_with("task1,1,blind,optimised,0,"),
        "{}",
        lines[1]
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(
        json["trials"].as_array().unwrap().len(),
        report.trials.len()
    );
    assert_eq!(json["info"]["depth"], "oracle");
    assert_eq!(json["info"]["insertion"], "optimised");
    assert!(json["trials"][0]["metrics"].get("wall_time_s").is_none());
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    assert!(timing["mean_trial_wall_s"].as_f64().unwrap() > 0.0);
    for png in ["fig7.png", "boxplots.png", "difficulty.png"] {
        assert_eq!(
            &std::fs::read(out.join(png)).unwrap()[1..4],
            b"PNG",
            "{png}"
        );
    }
    let stats = std::fs::read_to_string(out.join("stats.csv")).unwrap();
    assert!(stats.lines().count() > 1 && stats.contains("success,visual-mpc,planning,1,"));
    assert!(out.join("trials/task1-planning-0/metrics.json").is_file());
    assert!(out
        .join("trials/anatomy00-velocity-law-0/metrics.json")
        .is_file());
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn results_are_byte_identical_with_one_and_two_jobs() {
    let run_with = |jobs: usize| {
        let out = out_dir(&format!("jobs{jobs}"));
        let opts = ExperimentOptions {
            tasks: vec![],
            anatomies: 1,
            trials: 2,
            jobs,
            controllers: vec![Controller::PLANNING, Controller::VELOCITY_LAW],
            scenario_dir: scenarios(),
            out: out.clone(),
            goal_advance_m: Some(0.02),
            time_limit_s: Some(20.0),
            progress: false,
            seed: 5,
            ..Default::default()
        };
        run(&opts).expect("the experiment runs");
        let files: Vec<Vec<u8>> = ["results.csv", "results.json", "table.md", "stats.csv"]
            .iter()
            .map(|f| std::fs::read(out.join(f)).unwrap())
            .collect();
        std::fs::remove_dir_all(&out).ok();
        files
    };
    let (a, b) = (run_with(1), run_with(2));
    for (k, name) in ["results.csv", "results.json", "table.md", "stats.csv"]
        .iter()
        .enumerate()
    {
        assert!(a[k] == b[k], "{name} differs between --jobs 1 and --jobs 2");
    }
}

#[test]
fn a_scenario_file_is_a_case_of_its_own() {
    use endotwin::experiment::plan;
    use endotwin_sim::config::PhantomConfig;
    // Planned from another folder: the mesh colon's relative paths resolve against the file's
    // own folder, and the case is named by the file's stem.
    let elsewhere = out_dir("file-base");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let ct = scenarios().join("ct-colon.toml");
    let opts = ExperimentOptions {
        tasks: vec![],
        scenario_files: vec![ct.clone()],
        trials: 2,
        controllers: vec![Controller::VISUAL_MPC],
        scenario_dir: elsewhere.clone(),
        out: elsewhere.join("out"),
        progress: false,
        ..Default::default()
    };
    let specs = plan(&opts).expect("the file case plans");
    assert_eq!(specs.len(), 2);
    for s in &specs {
        assert_eq!(
            (s.case.as_str(), s.task, s.anatomy),
            ("ct-colon", None, None)
        );
        let PhantomConfig::Mesh {
            path, centreline, ..
        } = &s.scenario.twin.phantom
        else {
            panic!("ct-colon.toml is a mesh phantom");
        };
        let c = centreline.as_ref().expect("its centreline");
        assert!(path.is_absolute() && path.is_file(), "{}", path.display());
        assert!(c.is_absolute() && c.is_file(), "{}", c.display());
        assert!(s.scenario.depth.model.is_absolute());
    }
    assert_ne!(
        specs[0].randomisation, specs[1].randomisation,
        "trials are randomised as a task's are"
    );
    // A file named like a task is refused, naming the clash.
    let clash = elsewhere.join("task1.toml");
    std::fs::copy(scenarios().join("task1.toml"), &clash).unwrap();
    let err = plan(&ExperimentOptions {
        tasks: vec![1],
        scenario_files: vec![clash],
        ..opts.clone()
    })
    .unwrap_err();
    assert!(format!("{err:#}").contains("both named `task1`"), "{err:#}");

    // A shortened run of a file case: Table I's cells and claim section under its own name,
    // with no paper figures beside it.
    let pipe = elsewhere.join("my-pipe.toml");
    std::fs::copy(scenarios().join("task1.toml"), &pipe).unwrap();
    let out = elsewhere.join("run");
    let report = run(&ExperimentOptions {
        scenario_files: vec![pipe],
        trials: 1,
        jobs: 2,
        controllers: vec![Controller::PLANNING, Controller::VISUAL_MPC],
        out: out.clone(),
        goal_advance_m: Some(0.02),
        time_limit_s: Some(30.0),
        ..opts.clone()
    })
    .expect("the file case runs");
    assert_eq!(report.trials.len(), 2);
    assert!(report
        .trials
        .iter()
        .all(|t| t.case == "my-pipe" && t.error.is_none() && t.metrics.success));
    assert_eq!(report.cells.len(), 2);
    assert!(report
        .cells
        .iter()
        .all(|c| c.case == "my-pipe" && c.task.is_none()));
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(table.contains("| my-pipe | planning | 1/1 |"), "{table}");
    assert!(table.contains("| n/a |"), "no paper figures: {table}");
    assert!(!table.contains("125 ± 11"), "{table}");
    assert!(
        table.contains("**my-pipe** (success: planning 1/1"),
        "{table}"
    );
    assert!(table.contains("scenario files [\"my-pipe\"]"), "{table}");
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert!(
        csv.lines()
            .nth(1)
            .unwrap()
            .starts_with("my-pipe,,planning,"),
        "{csv}"
    );
    std::fs::remove_dir_all(&elsewhere).ok();
}
