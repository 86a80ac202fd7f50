//! The mesh loaders: OBJ, ASCII STL and binary STL bytes through the whole import pipeline
//! of a mesh phantom (parse, scale, check and repair, centreline extraction, orientation).
#![no_main]

use std::path::Path;

use endotwin_sim::phantom::Phantom;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, bytes)) = data.split_first() else { return };
    let path = if sel % 2 == 0 { Path::new("fuzz.obj") } else { Path::new("fuzz.stl") };
    let scale = [1.0, 1e-3, 0.01][(sel as usize / 2) % 3];
    if let Ok(p) = Phantom::from_mesh_bytes(bytes, path, None, scale) {
        assert!(!p.mesh.triangles.is_empty());
        assert!(p.mesh.vertices.iter().flatten().all(|v| v.is_finite()));
        let n = p.mesh.vertices.len() as u32;
        assert!(p.mesh.triangles.iter().flatten().all(|&i| i < n));
        let _ = p.goal_s_m();
    }
});
