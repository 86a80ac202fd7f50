//! The rendering benchmark: frames per second of render plus read-back along a phantom's
//! centreline. A benchmark, not simulation logic: it reads the wall clock.

use std::time::Instant;

use endotwin_hal::Stamp;
use serde::Serialize;

use super::adapter::AdapterDescription;
use super::error::RenderError;
use super::flythrough;
use super::renderer::Renderer;
use crate::config::{CameraConfig, LightConfig};
use crate::phantom::Phantom;
use crate::rng::SimRng;

/// Figures of a rendering benchmark.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RenderBench {
    /// Frames per second, rendering plus read-back of colour and depth to the CPU.
    pub fps: f64,
    /// Mean time per frame, in milliseconds.
    pub mean_ms: f64,
    /// Median time per frame, in milliseconds.
    pub median_ms: f64,
    /// Fastest frame, in milliseconds.
    pub min_ms: f64,
    /// Slowest frame, in milliseconds.
    pub max_ms: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Frames timed (after warm-up).
    pub frames: usize,
    /// Triangles of the phantom's mesh.
    pub triangles: usize,
    /// Triangles drawn per frame, mean (after culling and level of detail).
    pub drawn_triangles_mean: f64,
    /// Whether distant chunks were drawn coarser ([`Renderer::set_level_of_detail`]).
    pub level_of_detail: bool,
    /// Fraction of frames drawn twice (the distance culling's limit was reached).
    pub redraw_fraction: f64,
    /// The adapter used.
    pub adapter: AdapterDescription,
}

/// Times `frames` renders (plus read-back) of `phantom` with the camera moving along its
/// centreline (3 warm-up frames first). A benchmark, not simulation logic: it reads the wall clock.
pub fn bench_render(
    phantom: &Phantom,
    camera: &CameraConfig,
    lights: &LightConfig,
    frames: usize,
    level_of_detail: bool,
) -> Result<RenderBench, RenderError> {
    let mut r = Renderer::new(phantom, camera, lights)?;
    r.set_level_of_detail(level_of_detail);
    let poses = flythrough::centreline_poses(phantom, frames.max(1), None)?;
    let mut rng = SimRng::new(0).fork("bench.render");
    for p in poses.iter().take(3) {
        r.render(&p.world_from_camera, Stamp::default(), &mut rng)?;
    }
    let mut ms = Vec::with_capacity(poses.len());
    let mut drawn = 0usize;
    let start = Instant::now();
    for (i, p) in poses.iter().enumerate() {
        let t = Instant::now();
        r.render(
            &p.world_from_camera,
            Stamp::new(i as u64, i as u64),
            &mut rng,
        )?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        drawn += r.last_drawn_triangles();
    }
    let total = start.elapsed().as_secs_f64();
    ms.sort_by(f64::total_cmp);
    let n = poses.len();
    Ok(RenderBench {
        fps: n as f64 / total,
        mean_ms: total * 1e3 / n as f64,
        median_ms: ms[ms.len() / 2],
        min_ms: ms[0],
        max_ms: ms[ms.len() - 1],
        width: camera.width,
        height: camera.height,
        frames: n,
        triangles: r.triangles(),
        drawn_triangles_mean: drawn as f64 / n.max(1) as f64,
        level_of_detail: r.level_of_detail(),
        redraw_fraction: r.redraws() as f64 / (n + 3).max(1) as f64,
        adapter: r.adapter().clone(),
    })
}
