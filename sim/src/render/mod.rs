//! The endoscope camera: headless wgpu rendering of the phantom, with true depth.
//!
//! # Method
//!
//! An equidistant fisheye cannot be rasterised exactly with a linear projection. The renderer
//! draws the phantom in a **geometry pass**, projecting each *vertex* with the exact fisheye model
//! (the same [`CameraIntrinsics`](endotwin_hal::CameraIntrinsics) the frame carries), and then makes the *depth exact per
//! pixel*: the interpolated camera-frame position of a fragment is an affine combination of
//! the triangle's vertices, so it lies on the triangle's plane and its screen derivatives
//! span that plane; the fragment intersects its own pixel's fisheye ray (the inverse lens
//! model) with that plane. The per-pixel depth is therefore the exact ray distance to the
//! mesh wherever the rasterised triangle is the one the ray hits; the approximation is only
//! that triangle edges are straight in the image while the fisheye bends them, which moves
//! pixels near an edge to the neighbouring triangle's plane (a sub-0.1 mm error on a smooth
//! mesh whose triangles are small compared with their distance; larger only right at
//! silhouettes and for triangles closer to the lens than their own size).
//!
//! Chosen over cube-map rendering plus remapping (five perspective passes plus a resampling
//! pass: about five times the rasterisation work, and depth resampling errors at
//! discontinuities) and over compute-shader ray casting (a BVH walk per pixel is far slower
//! on the 2-core software rasteriser). See `tests/render.rs` for the measured depth error.
//!
//! Measured (tests/render.rs, llvmpipe): on the axis of a closed 128-sided tube the depth is
//! within 3.0e-4 of the analytic cylinder/cap distance at every pixel (the polygon's own
//! 1 - cos(pi/128)); against parry ray casts on the same mesh, 0.004 mm on a folded bent tube
//! and 0.02 mm with the lens 5 mm from the wall of a generator-like (48 x 4 mm) mesh.
//!
//! The geometry pass writes each pixel's ray distance and shading normal; a **shading pass**
//! (one triangle over the image) then lights each pixel once from them (see "Deferred shading").
//!
//! # Cost
//!
//! On a 2-core software rasteriser the frame time is dominated by the number of triangles
//! covering pixels (llvmpipe shades at least a 4 x 4 block per triangle), not by the shading:
//! a 30 000-triangle tube renders at about 80 FPS at 256 x 256 including read-back on the
//! shared build machine (fastest frames 9.5 ms), 4 times fewer triangles at about 170 FPS.
//! Run `cargo bench -p endotwin-sim --bench render --profile dev` or [`bench_render`].
//!
//! # Deferred shading
//!
//! llvmpipe shades whole 2 x 2 quads (in 4 x 4 blocks) for every triangle that touches them, and
//! near the lens and along the folds most triangles cover a few pixels, so shading at rasterisation
//! ran the procedural mucosa texture (five value-noise octaves, 40 hashes), the lights and the
//! sensor noise several times per pixel. The geometry pass now computes only what needs the
//! triangle (the plane intersection with the pixel's ray, which uses the screen derivatives, the
//! wrap-around test and the oriented shading normal) and stores the ray distance and the normal as
//! the bits of their f32 values (`R32Uint`, `Rgba32Uint`: the GL backend cannot render to f32
//! targets); the shading pass recomputes the pixel's ray with the same function and lights it with
//! the same code. Measured on 150 randomised frames of each task phantom (`endotwin render
//! --randomize --seed 5`): images and depths **byte-identical** to the single-pass renderer's;
//! 128 x 128 Task 3 frames take 3.4 instead of 4.7 ms on one llvmpipe thread (the same minute,
//! loaded by other builds). A shader that writes only depth takes 1.4 ms: the rest is shading.
//!
//! # Back-face culling
//!
//! Triangles seen from their outer side are not drawn. A [`Phantom`](crate::phantom::Phantom)'s triangles face into
//! the lumen (its invariant), so from a lens inside the lumen the first surface a ray meets
//! faces the lens; the outer sides of the walls beyond a bend (a layer behind every visible
//! wall) cost rasterisation and depth tests only. Measured on 150 randomised frames of each
//! task phantom and the unseen generated one (`endotwin render --randomize --seed 5`): the
//! images and depths are byte-identical except at 4 to 33 single pixels a set, silhouette
//! pixels where a triangle seen edge-on had won the depth test (depth changes of 0.1 mm, and
//! once 154 -> 410 mm where the farther wall behind the silhouette is now the one seen);
//! 128 x 128 frames take 4.7 instead of 5.9 ms on one llvmpipe thread (Task 1 and 3, quiet).
//! A lens outside the lumen would see through the near wall to the inside of the far one.
//!
//! # Distance culling
//!
//! Chunks ([`cull`]) that lie wholly beyond a distance `F` of the lens are not drawn. `F` is
//! 1.5 x the deepest pixel of the previous frame + 3 cm (at least 0.1 m). Such a frame is kept
//! only if its deepest pixel `d` satisfies 1.2 d + 3 cm <= `F` and no pixel is empty: then every
//! pixel's surface lies well in front of every skipped triangle (whose interpolated z-buffer
//! values all exceed `F`), so the depth tests, and with them the frame, are the same as with
//! nothing skipped. Otherwise the frame is drawn again whole ([`Renderer::redraws`]). Measured:
//! the 600 frames of the back-face comparison above are byte-identical with and without it;
//! 1 % of Task 1 and Task 3 benchmark frames are drawn twice.
//!
//! # Level of detail
//!
//! With [`CameraConfig::level_of_detail`](crate::config::CameraConfig::level_of_detail) (off by default), distant chunks of the builtin and
//! generated phantoms (ring sweeps) are drawn from every 2nd to 16th ring within a
//! quarter-pixel displacement bound and a 4-pixel edge limit ([`lod`]). Measured on the same
//! 150-frame sets against the exact mesh: Task 1 and Task 2 frames differ by less than 0.001 grey
//! levels on average (at most 4 and 6 levels at single pixels); ray depth is unchanged at the 99th
//! percentile (single silhouette pixels up to 20 % and 1 %); the deepest-5 % region is the same.
//! Task 1 draws 6 550 instead of 13 300 triangles a frame, 4.2 instead of 4.6 ms (one llvmpipe
//! thread, loaded by one other job). Without the edge limit it drew 3 500 (3.6 ms), but long
//! coarse triangles seen obliquely near the lens left holes (a `tests/render.rs` check found one).
//! Task 3 and the unseen phantom are unchanged: their folds and bends leave no chunk coarsenable
//! within the bound at the distances they are seen.
//!
//! # Outputs
//!
//! [`RenderedFrame::depth_m`] is the **ray distance** (Euclidean distance from the camera
//! centre along each pixel's ray, `DepthKind::MetricRay` in the controller's
//! terms), in metres, row-major, top row first; NaN where the ray meets no
//! surface. It is ground truth for the twin only.
//!
//! # Adapters
//!
//! The environment variable `ENDOTWIN_ADAPTER` (`auto`, `gl`, `vulkan`) takes precedence over
//! [`CameraConfig::adapter`](crate::config::CameraConfig::adapter). `auto` prefers a hardware
//! GPU (Vulkan before GL), else a software rasteriser (GL's llvmpipe before Vulkan's lavapipe,
//! measured slightly faster). The choice is logged with `tracing`.
//!
//! # Modules
//!
//! [`Renderer`] (in `renderer`) builds on, in dependency order: `error` ([`RenderError`]),
//! `driver_lock` (the process-wide driver lock), `adapter` ([`AdapterChoice`], the ranking and
//! the device), `distance_cull` ([`FAR_M`] and the redraw rule), [`chunk`], [`lod`], [`cull`],
//! `mesh_upload` (vertices, normals, index buffer, chunks), `uniforms`, `readback` (the
//! mappable buffer and its decoding) and `pipeline` (the two passes, their targets and bind
//! groups). [`flythrough`] holds the camera's path through a phantom, `bench` the rendering
//! benchmark ([`bench_render`]).

mod adapter;
mod bench;
pub mod camera;
pub mod chunk;
pub mod cull;
mod distance_cull;
mod driver_lock;
mod error;
pub mod flythrough;
pub mod lens;
pub mod lighting;
pub mod lod;
mod mesh_upload;
mod pipeline;
mod readback;
mod renderer;
pub mod testmesh;
pub mod texture;
mod uniforms;

pub use adapter::{list_adapters, AdapterChoice, AdapterDescription};
pub use bench::{bench_render, RenderBench};
pub use camera::SimCamera;
pub use distance_cull::FAR_M;
pub use error::{RenderError, ADAPTER_ENV};
pub use renderer::{RenderedFrame, Renderer};
