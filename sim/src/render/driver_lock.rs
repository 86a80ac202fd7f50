//! The process-wide lock on the graphics driver.

use std::sync::Mutex;

/// Serialises every use of the graphics driver across threads: making a renderer's wgpu
/// objects, drawing and reading a frame, and dropping them. `endotwin experiment` runs trials
/// in parallel threads, each with its own renderer, and on a software rasteriser all of them
/// share one driver screen: Mesa's llvmpipe shares its rasteriser between contexts, and wgpu's
/// GL backend shares EGL's process-wide display state between instances (gfx-rs/wgpu issue
/// 4293). Measured: the Table I run crashed (SIGSEGV inside `swrast_dri.so`, under
/// `Queue::submit`, while the other trial's thread waited on a lock in the same driver path)
/// twice in 3 runs with the deferred renderer's texture-reading shading pass, after 3 and 21
/// minutes; with this lock it ran to the end. A frame is a few milliseconds of a trial's
/// 33 ms control step, so two jobs rarely wait for each other.
pub(super) static GPU_ACCESS: Mutex<()> = Mutex::new(());

pub(super) fn gpu_access() -> std::sync::MutexGuard<'static, ()> {
    GPU_ACCESS
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}
