//! The twin's side of the recordings: opens a [`Recorder`] for a scenario and fills the
//! simulator-independent [`TruthView`] from the sim's ground truth.

use std::path::Path;

use anyhow::Result;
use endotwin_controller::Navigator;
use endotwin_hal::CameraFrame;
use endotwin_sim::truth::ScopeTruth;
use endotwin_sim::twin::{CameraTruth, Twin};

use crate::record::{Recorder, RecordingSetup, TruthView};
use crate::scenario::Scenario;

/// JPEG quality of the recorded camera images (the twin's 128 x 128 frames stay near 5 kB).
pub const JPEG_QUALITY: u8 = 85;

/// Opens the recording of a twin run of `s` and logs the phantom.
pub fn open(
    path: &Path,
    s: &Scenario,
    twin: &Twin,
    nav: &Navigator,
    depth_source: &str,
) -> Result<Recorder> {
    let setup = RecordingSetup {
        name: format!("{} {} seed {}", s.name, s.controller.method.name(), s.seed),
        with_truth: true,
        depth_source: depth_source.to_string(),
        intrinsics: twin.intrinsics(),
        centred_error: nav.params().insertion.centred_error,
        fibre_base: nalgebra::Isometry3::identity(),
        jpeg_quality: JPEG_QUALITY,
        depth_every: crate::record::DEPTH_EVERY,
    };
    let mut rec = Recorder::create(path, setup)?;
    let ph = twin.phantom();
    rec.log_phantom(&ph.mesh.vertices, &ph.mesh.triangles, &ph.centreline.points)?;
    Ok(rec)
}

/// The truth of one step. `camera` is the step's frame (if any): the renderer's depth is
/// attached only when it belongs to that frame.
pub fn truth_view<'a>(
    truth: &ScopeTruth,
    camera_truth: Option<&'a CameraTruth>,
    camera: Option<&CameraFrame>,
) -> TruthView<'a> {
    let mut centreline = Vec::with_capacity(truth.joint_points_m.len() + 2);
    let b = truth.base.translation.vector;
    centreline.push([b.x, b.y, b.z]);
    centreline.extend_from_slice(&truth.joint_points_m);
    let c = truth.camera.translation.vector;
    centreline.push([c.x, c.y, c.z]);
    let depth_m = match (camera_truth, camera) {
        (Some(ct), Some(f)) if ct.stamp == f.stamp => Some(ct.depth_m.as_slice()),
        _ => None,
    };
    TruthView {
        scope_centreline_m: centreline,
        camera_pose: truth.camera,
        fibre_base: truth.base,
        depth_m,
        bending_energy_j: truth.bending_energy_j,
        torsion_energy_j: truth.torsion_energy_j,
        max_contact_force_n: truth.max_contact_force_n(),
        max_penetration_m: truth.max_penetration_m,
        progress_m: truth.progress_m,
        contact_points_m: truth.contacts.iter().map(|c| c.point_m).collect(),
    }
}
