//! The scenario of one of the benchmark's randomised anatomies (`endotwin phantom anatomy`,
//! `endotwin experiment --anatomies`, `endotwin depth-eval`'s held-out anatomies): Task 3's
//! scope and settings around the anatomy's phantom.

use std::path::Path;

use anyhow::Result;
use endotwin_sim::anatomy::Anatomy;
use endotwin_sim::config::{PhantomConfig, WallModel};

use crate::scenario::Scenario;

/// The scenario of a randomised anatomy: `task3.toml` of `scenario_dir` (its scope, motors,
/// controller and limits) with the anatomy's phantom and the scope's start in the anal canal
/// ([`Anatomy::initial_insertion_m`]); on the compliant colon (`tissue`, or `task3.toml`'s own
/// `tissue.model`) with the anatomy's own segments ([`Anatomy::tissue_segments`]).
pub fn anatomy_scenario(
    a: &Anatomy,
    scenario_dir: &Path,
    tissue: Option<WallModel>,
) -> Result<Scenario> {
    let mut s = Scenario::load(&scenario_dir.join("task3.toml"))?;
    s.name = format!("anatomy{:02}", a.index);
    s.twin.phantom = PhantomConfig::Generated(a.generator.clone());
    s.twin.endoscope.initial_insertion_m =
        a.initial_insertion_m(s.twin.endoscope.initial_insertion_m);
    if let Some(m) = tissue {
        s.twin.tissue.model = m;
    }
    if s.twin.tissue.model == WallModel::Compliant {
        s.twin.tissue.segments = a.tissue_segments();
    }
    Ok(s)
}
