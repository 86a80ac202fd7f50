//! The dependency rule of DESIGN.md: the controller runs on the robot, so its dependency tree
//! contains no simulator, physics, renderer or viewer crate; the twin contains no controller
//! code (the two meet only in the root package's runner).

use std::process::Command;

fn tree(package: &str) -> String {
    tree_edges(package, "normal,build")
}

/// `cargo tree -p PACKAGE -e EDGES`, one package name and version a line.
fn tree_edges(package: &str, edges: &str) -> String {
    let cargo = env!("CARGO");
    let out = Command::new(cargo)
        .args([
            "tree",
            "--offline",
            "-p",
            package,
            "-e",
            edges,
            "--prefix",
            "none",
            "--format",
            "{p}",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "cargo tree -p {package} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

fn crate_names(tree: &str) -> Vec<String> {
    tree.lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect()
}

#[test]
fn controller_has_no_sim_or_viewer_dependency() {
    let names = crate_names(&tree("endotwin-controller"));
    assert!(
        names.iter().any(|n| n == "nalgebra"),
        "sanity: the tree lists nalgebra: {names:?}"
    );
    for forbidden in [
        "endotwin-sim",
        "rapier3d",
        "parry3d",
        "wgpu",
        "rerun",
        "re_sdk",
    ] {
        assert!(
            !names.iter().any(|n| n == forbidden),
            "endotwin-controller depends on {forbidden}"
        );
    }
}

#[test]
fn hal_has_no_simulator_or_viewer_dependency() {
    let names = crate_names(&tree("endotwin-hal"));
    for forbidden in [
        "endotwin-sim",
        "endotwin-controller",
        "rapier3d",
        "parry3d",
        "wgpu",
        "rerun",
        "nalgebra",
    ] {
        assert!(
            !names.iter().any(|n| n == forbidden),
            "endotwin-hal depends on {forbidden}"
        );
    }
}

#[test]
fn sim_has_no_controller_dependency() {
    // Dev-dependencies too: a test of the twin that needs the controller belongs to the root
    // package (`tests/fibre.rs`).
    let names = crate_names(&tree_edges("endotwin-sim", "normal,build,dev"));
    assert!(
        names.iter().any(|n| n == "endotwin-hal"),
        "sanity: the tree lists endotwin-hal: {names:?}"
    );
    assert!(
        !names.iter().any(|n| n == "endotwin-controller"),
        "endotwin-sim depends on endotwin-controller: the twin and the controller meet only in the root package"
    );
}

#[test]
fn the_check_would_catch_a_violation() {
    // The same check on the sim crate must find rapier3d, or the test above proves nothing.
    let names = crate_names(&tree("endotwin-sim"));
    assert!(names.iter().any(|n| n == "rapier3d"));
    // And the root package, which binds both, lists the controller.
    let root = crate_names(&tree("endotwin"));
    assert!(root.iter().any(|n| n == "endotwin-controller"));
}

#[test]
fn only_the_root_package_records() {
    // Rerun (the recordings) is a dependency of the root package only.
    let sim = crate_names(&tree("endotwin-sim"));
    for forbidden in ["rerun", "re_sdk"] {
        assert!(
            !sim.iter().any(|n| n == forbidden),
            "endotwin-sim depends on {forbidden}"
        );
    }
    let root = crate_names(&tree("endotwin"));
    assert!(
        root.iter().any(|n| n == "rerun"),
        "sanity: the root package's tree lists rerun"
    );
}

/// Source files of a folder, recursively, with their text.
fn sources(dir: &std::path::Path, out: &mut Vec<(std::path::PathBuf, String)>) {
    for e in std::fs::read_dir(dir).expect("read_dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push((p.clone(), std::fs::read_to_string(&p).expect("read")));
        }
    }
}

/// Lines of `files` that read a clock (comments excluded).
fn clock_reads(files: &[(std::path::PathBuf, String)]) -> Vec<String> {
    let mut hits = Vec::new();
    for (p, text) in files {
        for (i, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            if ["Instant::now", "SystemTime::now"]
                .iter()
                .any(|c| code.contains(c))
            {
                hits.push(format!("{}:{}: {}", p.display(), i + 1, line.trim()));
            }
        }
    }
    hits
}

#[test]
fn the_controller_reads_no_clock() {
    // Its commands depend on its inputs alone (the stamps it is given), on the twin and on the
    // robot; wall-time telemetry comes from a clock the caller injects (`Navigator::with_stopwatch`).
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    sources(&root.join("controller/src"), &mut files);
    assert!(
        files.len() > 10,
        "sanity: the controller's sources were found"
    );
    let hits = clock_reads(&files);
    assert!(
        hits.is_empty(),
        "the controller reads a clock:\n{}",
        hits.join("\n")
    );
    // The same scan finds the runner's clock, or the check above proves nothing.
    let mut runner = Vec::new();
    sources(&root.join("src"), &mut runner);
    assert!(!clock_reads(&runner).is_empty());
}

/// The root package's modules (`src/*.rs`) that import each other, outside their tests: each
/// pair a circle. Settings go one way (scenario -> safety, faults; twin_run -> depth_eval,
/// metrics), so a module can be read without the one that uses it.
#[test]
fn root_modules_import_one_way() {
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut uses = std::collections::BTreeMap::new();
    for entry in std::fs::read_dir(&src).expect("src/") {
        let path = entry.expect("entry").path();
        let name = match path.file_stem().and_then(|s| s.to_str()) {
            Some(n) if path.extension().is_some_and(|e| e == "rs") => n.to_string(),
            _ => continue,
        };
        let text = std::fs::read_to_string(&path).expect("module text");
        let body = text.split("#[cfg(test)]").next().unwrap_or_default();
        let mut deps = std::collections::BTreeSet::new();
        for (i, _) in body.match_indices("crate::") {
            let rest = &body[i + "crate::".len()..];
            let m: String = rest
                .chars()
                .take_while(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || *c == '_')
                .collect();
            if !m.is_empty() && m != name {
                deps.insert(m);
            }
        }
        for block in body.split("use crate::{").skip(1) {
            let list = block.split('}').next().unwrap_or_default();
            for item in list.split(',') {
                if let Some((m, _)) = item.trim().split_once("::") {
                    deps.insert(m.trim().to_string());
                }
            }
        }
        uses.insert(name, deps);
    }
    // Not yet broken (issue 23): the experiment and its plots.
    let known = [("experiment", "plots")];
    let mut circles = vec![];
    for (a, deps) in &uses {
        for b in deps {
            if a < b
                && uses.get(b).is_some_and(|d| d.contains(a))
                && !known.contains(&(a.as_str(), b.as_str()))
            {
                circles.push(format!("{a} <-> {b}"));
            }
        }
    }
    assert!(
        circles.is_empty(),
        "modules importing each other: {circles:?}"
    );
}
