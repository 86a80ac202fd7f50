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

// ---------------------------------------------------------------------------------------------
// No import circles between the modules of one crate.
//
// A module that uses another which uses it back cannot be read, tested or moved alone: shared
// types go to the module they belong to (or a small one named after what they do) so that each
// dependency goes one way. The scan reads each module file's `crate::a::b`, `super::a` and
// `self::a` paths (in `use` items and in code, grouped `{..}` uses included; comments and string
// literals excluded), resolves each to the deepest module file it names, and looks for strongly
// connected sets of modules. A parent's plain `child::x` paths are not scanned (a `mod.rs` that
// re-exports its children is their facade, not a circle). Test code (items and module files
// under `#[cfg(test)]`) is left out: a test may use any module's helpers.

/// Circles known and being broken elsewhere; each entry is one module pair (crate source
/// folder, module, module). A strongly connected set of modules passes only when it is exactly
/// the union of entries that lie in it; nothing else may form a circle.
const ALLOWED_CIRCLES: &[(&str, &str, &str)] = &[];

/// Whether the circle `set` of the crate in `dir` is made only of allowed pairs.
fn allowed(dir: &str, set: &[String]) -> bool {
    let mut covered: Vec<&str> = ALLOWED_CIRCLES
        .iter()
        .filter(|&&(d, a, b)| d == dir && set.iter().any(|m| m == a) && set.iter().any(|m| m == b))
        .flat_map(|&(_, a, b)| [a, b])
        .collect();
    covered.sort();
    covered.dedup();
    covered.len() == set.len()
}

/// `text` with comments, string and char literals replaced by spaces (line breaks kept).
fn code_only(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let blank = |ch: char| if ch == '\n' { '\n' } else { ' ' };
    let mut i = 0;
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            while i < c.len() && c[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if c[i] == '/' && next == Some('*') {
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    out.push(blank(c[i]));
                    i += 1;
                }
            }
        } else if c[i] == 'r' && (next == Some('"') || next == Some('#')) && {
            let mut j = i + 1;
            while c.get(j) == Some(&'#') {
                j += 1;
            }
            c.get(j) == Some(&'"') && (i == 0 || !is_ident(c[i - 1]))
        } {
            // A raw string: r"..", r#".."#, ...
            let mut j = i + 1;
            let mut hashes = 0;
            while c[j] == '#' {
                hashes += 1;
                j += 1;
            }
            j += 1;
            while j < c.len() {
                if c[j] == '"' && (0..hashes).all(|k| c.get(j + 1 + k) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            for &ch in &c[i..j.min(c.len())] {
                out.push(blank(ch));
            }
            i = j;
        } else if c[i] == '"' {
            out.push(' ');
            i += 1;
            while i < c.len() && c[i] != '"' {
                if c[i] == '\\' {
                    out.push(' ');
                    i += 1;
                }
                if i < c.len() {
                    out.push(blank(c[i]));
                    i += 1;
                }
            }
            out.push(' ');
            i += 1;
        } else if c[i] == '\'' && (c.get(i + 2) == Some(&'\'') || next == Some('\\')) {
            // A char literal ('x', '\n', '\u{7b}'); a lifetime has no closing quote.
            let mut j = i + 1;
            if c[j] == '\\' {
                j += 2;
            } else {
                j += 1;
            }
            while j < c.len() && c[j] != '\'' {
                j += 1;
            }
            for _ in i..=j.min(c.len() - 1) {
                out.push(' ');
            }
            i = j + 1;
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

fn is_ident(ch: char) -> bool {
    ch.is_alphanumeric() || ch == '_'
}

/// One scanned path: where it starts (`crate`, `super`, `self`, how many `super`s), its
/// segments, and its line.
struct PathRef {
    root: &'static str,
    supers: usize,
    segments: Vec<String>,
    line: usize,
    /// Inside an inline `mod x { .. }` of the file (where `super` is the file's own module).
    inline: bool,
    /// In test code (an item under `#[cfg(test)]`).
    test: bool,
}

/// The paths of a group `{a, b::c, d::{e, f}}` starting after `{` at `i`; returns the index
/// after the closing brace.
fn group(c: &[char], mut i: usize, prefix: &[String], out: &mut Vec<Vec<String>>) -> usize {
    let mut cur: Vec<String> = prefix.to_vec();
    let mut word = String::new();
    while i < c.len() {
        let ch = c[i];
        if is_ident(ch) {
            word.push(ch);
            i += 1;
            continue;
        }
        if !word.is_empty() {
            cur.push(std::mem::take(&mut word));
        }
        match ch {
            ':' => i += 1,
            '{' => {
                i = group(c, i + 1, &cur, out);
                cur = prefix.to_vec();
                continue;
            }
            ',' | '}' => {
                if cur.len() > prefix.len() {
                    out.push(std::mem::replace(&mut cur, prefix.to_vec()));
                }
                cur = prefix.to_vec();
                i += 1;
                if ch == '}' {
                    return i;
                }
            }
            _ => {
                // `as name`, `*`, white space: the path so far is what counts.
                i += 1;
            }
        }
    }
    i
}

/// The `crate::` / `super::` / `self::` paths of a file's code, and the child modules it
/// declares under `#[cfg(test)]` (their files are test code).
fn path_refs(code: &str) -> (Vec<PathRef>, Vec<String>) {
    let mut test_files = Vec::new();
    let c: Vec<char> = code.chars().collect();
    let mut refs = Vec::new();
    let mut depth = 0usize;
    // Brace depths at which inline modules opened.
    let mut inline_mods: Vec<usize> = Vec::new();
    let mut pending_mod = false;
    // `#[cfg(test)]` seen, its item not yet ended; brace depths at which test items opened.
    let mut test_pending = false;
    let mut test_items: Vec<usize> = Vec::new();
    let mut last_mod: Option<String> = None;
    let (mut line, mut counted) = (1, 0);
    let mut i = 0;
    while i < c.len() {
        let ch = c[i];
        if ch == '#' {
            let rest: String = c[i..c.len().min(i + 40)]
                .iter()
                .filter(|ch| !ch.is_whitespace())
                .collect();
            if rest.starts_with("#[cfg(test)]") {
                test_pending = true;
                last_mod = None;
            }
        }
        if ch == '{' {
            depth += 1;
            if pending_mod {
                inline_mods.push(depth);
                pending_mod = false;
            }
            if test_pending {
                test_items.push(depth);
                test_pending = false;
            }
            i += 1;
            continue;
        }
        if ch == '}' {
            if inline_mods.last() == Some(&depth) {
                inline_mods.pop();
            }
            if test_items.last() == Some(&depth) {
                test_items.pop();
            }
            depth = depth.saturating_sub(1);
            i += 1;
            continue;
        }
        if ch == ';' {
            pending_mod = false;
            if test_pending {
                // `#[cfg(test)] mod name;`: the file `name.rs` is test code.
                if let Some(m) = last_mod.take() {
                    test_files.push(m);
                }
                test_pending = false;
            }
        }
        if !is_ident(ch) || (i > 0 && (is_ident(c[i - 1]) || c[i - 1] == ':')) {
            i += 1;
            continue;
        }
        let start = i;
        while i < c.len() && is_ident(c[i]) {
            i += 1;
        }
        let word: String = c[start..i].iter().collect();
        if word == "mod" {
            pending_mod = true;
            let mut j = i;
            while c.get(j).is_some_and(|ch| ch.is_whitespace()) {
                j += 1;
            }
            let s = j;
            while j < c.len() && is_ident(c[j]) {
                j += 1;
            }
            last_mod = Some(c[s..j].iter().collect());
            continue;
        }
        let root = match word.as_str() {
            "crate" => "crate",
            "super" => "super",
            "self" => "self",
            _ => continue,
        };
        if c.get(i) != Some(&':') || c.get(i + 1) != Some(&':') {
            continue;
        }
        line += c[counted..start].iter().filter(|&&ch| ch == '\n').count();
        counted = start;
        let mut supers = usize::from(root == "super");
        let mut segments: Vec<String> = Vec::new();
        let mut groups: Vec<Vec<String>> = Vec::new();
        loop {
            // At `::`.
            if c.get(i) == Some(&':') && c.get(i + 1) == Some(&':') {
                i += 2;
            } else {
                break;
            }
            while c.get(i).is_some_and(|ch| ch.is_whitespace()) {
                i += 1;
            }
            if c.get(i) == Some(&'{') {
                i = group(&c, i + 1, &segments, &mut groups);
                break;
            }
            let s = i;
            while i < c.len() && is_ident(c[i]) {
                i += 1;
            }
            if s == i {
                break;
            }
            let seg: String = c[s..i].iter().collect();
            if seg == "super" && segments.is_empty() && root == "super" {
                supers += 1;
            } else {
                segments.push(seg);
            }
        }
        let inline = !inline_mods.is_empty();
        let test = test_pending || !test_items.is_empty();
        if groups.is_empty() {
            groups.push(segments);
        }
        for segments in groups {
            refs.push(PathRef {
                root,
                supers,
                segments,
                line,
                inline,
                test,
            });
        }
    }
    (refs, test_files)
}

/// The module a source file holds (`render/cull.rs` -> `render::cull`, `render/mod.rs` ->
/// `render`, `lib.rs` -> the crate root, ``).
fn module_of(src: &std::path::Path, file: &std::path::Path) -> String {
    let rel = file.strip_prefix(src).expect("under src");
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string())
        .collect();
    if matches!(parts.last().map(String::as_str), Some("mod")) {
        parts.pop();
    }
    if parts.len() == 1 && matches!(parts[0].as_str(), "lib" | "main") {
        parts.clear();
    }
    parts.join("::")
}

/// Edges `from -> to` between the module files of one crate, each with the first place that
/// makes it (`file:line`).
fn module_edges(
    src: &std::path::Path,
    files: &[(std::path::PathBuf, String)],
) -> std::collections::BTreeMap<(String, String), String> {
    let modules: std::collections::BTreeSet<String> =
        files.iter().map(|(p, _)| module_of(src, p)).collect();
    let scanned: Vec<(String, Vec<PathRef>, Vec<String>)> = files
        .iter()
        .map(|(p, text)| {
            let (refs, tests) = path_refs(&code_only(text));
            (module_of(src, p), refs, tests)
        })
        .collect();
    // Modules that are test code (declared under `#[cfg(test)]`), and everything below them.
    let test_modules: Vec<String> = scanned
        .iter()
        .flat_map(|(m, _, tests)| {
            tests.iter().map(move |t| {
                if m.is_empty() {
                    t.clone()
                } else {
                    format!("{m}::{t}")
                }
            })
        })
        .collect();
    let is_test_module = |m: &str| {
        test_modules
            .iter()
            .any(|t| m == t || m.starts_with(&format!("{t}::")))
    };
    let mut edges = std::collections::BTreeMap::new();
    for ((path, _), (this, refs, _)) in files.iter().zip(scanned) {
        if is_test_module(&this) {
            continue;
        }
        let this_parts: Vec<&str> = if this.is_empty() {
            Vec::new()
        } else {
            this.split("::").collect()
        };
        for r in refs.into_iter().filter(|r| !r.test) {
            let mut full: Vec<String> = match r.root {
                "crate" => Vec::new(),
                _ => {
                    // `self` and an inline module's first `super` name the file's own module.
                    let ups = if r.root == "self" {
                        0
                    } else {
                        r.supers - usize::from(r.inline)
                    };
                    if ups > this_parts.len() {
                        continue;
                    }
                    this_parts[..this_parts.len() - ups]
                        .iter()
                        .map(|s| s.to_string())
                        .collect()
                }
            };
            full.extend(r.segments);
            let target = (0..=full.len())
                .rev()
                .map(|k| full[..k].join("::"))
                .find(|m| modules.contains(m))
                .unwrap_or_default();
            if target.is_empty() || target == this {
                continue;
            }
            edges
                .entry((this.clone(), target))
                .or_insert_with(|| format!("{}:{}", path.display(), r.line));
        }
    }
    edges
}

/// The strongly connected sets of two or more modules (Tarjan's algorithm), each sorted.
fn circles(edges: &std::collections::BTreeMap<(String, String), String>) -> Vec<Vec<String>> {
    use std::collections::BTreeMap;
    let mut adj: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (a, b) in edges.keys() {
        adj.entry(a).or_default().push(b);
        adj.entry(b).or_default();
    }
    struct Tarjan<'a> {
        adj: &'a BTreeMap<&'a str, Vec<&'a str>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on_stack: std::collections::BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    impl<'a> Tarjan<'a> {
        fn visit(&mut self, v: &'a str) {
            let i = self.index.len();
            self.index.insert(v, i);
            self.low.insert(v, i);
            self.stack.push(v);
            self.on_stack.insert(v);
            for &w in &self.adj[v] {
                if !self.index.contains_key(w) {
                    self.visit(w);
                    let lw = self.low[w];
                    let lv = self.low.get_mut(v).expect("visited");
                    *lv = (*lv).min(lw);
                } else if self.on_stack.contains(w) {
                    let iw = self.index[w];
                    let lv = self.low.get_mut(v).expect("visited");
                    *lv = (*lv).min(iw);
                }
            }
            if self.low[v] == self.index[v] {
                let mut set = Vec::new();
                while let Some(w) = self.stack.pop() {
                    self.on_stack.remove(w);
                    set.push(w.to_string());
                    if w == v {
                        break;
                    }
                }
                if set.len() > 1 {
                    set.sort();
                    self.out.push(set);
                }
            }
        }
    }
    let mut t = Tarjan {
        adj: &adj,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on_stack: Default::default(),
        out: Vec::new(),
    };
    for &v in adj.keys() {
        if !t.index.contains_key(v) {
            t.visit(v);
        }
    }
    t.out
}

/// The circles of one crate's sources, each with the references that close it, in words.
fn crate_circles(src_dir: &str) -> Vec<(Vec<String>, String)> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let src = root.join(src_dir);
    let mut files = Vec::new();
    sources(&src, &mut files);
    files.sort();
    assert!(
        files.len() > 5,
        "sanity: the sources of {src_dir} were found"
    );
    let edges = module_edges(&src, &files);
    circles(&edges)
        .into_iter()
        .map(|set| {
            let why: Vec<String> = edges
                .iter()
                .filter(|((a, b), _)| set.contains(a) && set.contains(b))
                .map(|((a, b), at)| format!("  {a} -> {b} ({at})"))
                .collect();
            (set, why.join("\n"))
        })
        .collect()
}

#[test]
fn no_import_circles_between_modules() {
    let mut found = Vec::new();
    for dir in ["src", "sim/src", "controller/src", "hal/src"] {
        for (set, why) in crate_circles(dir) {
            if !allowed(dir, &set) {
                found.push(format!("{dir}: {}\n{why}", set.join(" <-> ")));
            }
        }
    }
    assert!(
        found.is_empty(),
        "import circles between modules (move the shared items so each dependency goes one way):\n{}",
        found.join("\n")
    );
}

#[test]
fn the_allowed_circles_still_exist() {
    // An entry of `ALLOWED_CIRCLES` that no longer closes is stale: remove it.
    for &(dir, a, b) in ALLOWED_CIRCLES {
        let circles = crate_circles(dir);
        assert!(
            circles
                .iter()
                .any(|(set, _)| set.contains(&a.into()) && set.contains(&b.into())),
            "{dir}: {a} <-> {b} is no longer a circle: remove it from ALLOWED_CIRCLES"
        );
    }
}

#[test]
fn the_circle_scan_would_catch_a_circle() {
    // The scan on made-up sources: grouped, nested and `super` paths are read; comments,
    // strings and an inline test module's `use super::*` are not references to other modules.
    let src = std::path::Path::new("/x/src");
    let file = |p: &str, t: &str| (src.join(p), t.to_string());
    let files = vec![
        file("lib.rs", "pub mod a; pub mod b; pub mod c; pub mod d;"),
        file(
            "a.rs",
            "use crate::{config, b::{X, Y as Z}};\n// use crate::d::W;\nconst S: &str = \"crate::d::W\";",
        ),
        file("b/mod.rs", "pub mod inner;\nfn f() -> c::T { crate::c::make() }"),
        file("b/inner.rs", "use super::super::d::Q;"),
        file("c.rs", "use super::a::Thing;\n#[cfg(test)]\nmod tests { use super::*; }"),
        file(
            "d.rs",
            "fn g() { let c = '{'; }\n#[cfg(test)]\nmod tests { use super::*; use crate::a::T; }\n#[cfg(test)]\nmod more;",
        ),
        file("d/more.rs", "use crate::b::V;"),
    ];
    let edges = module_edges(src, &files);
    let has = |a: &str, b: &str| edges.contains_key(&(a.to_string(), b.to_string()));
    assert!(has("a", "b") && has("b", "c") && has("c", "a") && has("b::inner", "d"));
    assert!(
        !has("a", "d"),
        "a comment or a string is no reference: {edges:?}"
    );
    assert!(!has("d", "c") && !has("c", "c"), "{edges:?}");
    assert!(
        !has("d", "a") && !has("d::more", "b"),
        "test code is left out: {edges:?}"
    );
    assert_eq!(
        circles(&edges),
        vec![vec!["a".to_string(), "b".into(), "c".into()]]
    );
}
