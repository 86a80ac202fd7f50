//! Where the shipped data (the `scenarios/` and `assets/` folders: the paper's tasks, the VDEN
//! weights, the phantoms) is found.
//!
//! In a source checkout it is the repository itself. An installed Python package carries its
//! own copy and names it with `ENDOTWIN_DATA` (set by `endotwin/__init__.py` on import), so the
//! package works without the checkout it was built from.

use std::path::PathBuf;

/// The environment variable that names a data folder (holding `scenarios/` and `assets/`).
pub const DATA_ENV: &str = "ENDOTWIN_DATA";

/// The folder holding `scenarios/` and `assets/`: `$ENDOTWIN_DATA` when it is set and holds a
/// `scenarios` folder, else the source checkout this binary was built from.
pub fn root() -> PathBuf {
    std::env::var_os(DATA_ENV)
        .map(PathBuf::from)
        .filter(|d| d.join("scenarios").is_dir())
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
}

/// The shipped scenarios' folder.
pub fn scenarios() -> PathBuf {
    root().join("scenarios")
}
