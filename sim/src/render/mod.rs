//! The endoscope camera: headless wgpu rendering of the phantom, with true depth.
//!
//! # Method
//!
//! An equidistant fisheye cannot be rasterised exactly with a linear projection. The renderer
//! draws the phantom in a **geometry pass**, projecting each *vertex* with the exact fisheye model
//! (the same [`CameraIntrinsics`] the frame carries), and then makes the *depth exact per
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
//! Triangles seen from their outer side are not drawn. A [`Phantom`]'s triangles face into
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
//! With [`CameraConfig::level_of_detail`] (off by default), distant chunks of the builtin and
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
//! [`CameraConfig::adapter`]. `auto` prefers a hardware GPU (Vulkan before GL), else a
//! software rasteriser (GL's llvmpipe before Vulkan's lavapipe, measured slightly faster). The choice is logged with `tracing`.

pub mod camera;
pub mod chunk;
pub mod cull;
pub mod flythrough;
pub mod lens;
pub mod lighting;
pub mod lod;
pub mod testmesh;
pub mod texture;

use std::mem::ManuallyDrop;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use endotwin_hal::{CameraFrame, CameraIntrinsics, Stamp};
use nalgebra::Isometry3;
use serde::Serialize;
use thiserror::Error;
use wgpu::util::DeviceExt;

use crate::config::{CameraConfig, LightConfig};
use crate::phantom::Phantom;
use crate::rng::SimRng;

pub use camera::SimCamera;

/// The environment variable that overrides the adapter choice.
pub const ADAPTER_ENV: &str = "ENDOTWIN_ADAPTER";

/// Far limit of the renderer's visibility buffer, in metres (beyond it nothing is drawn).
pub const FAR_M: f64 = 20.0;

/// Distance culling: a frame drawn within `F` is kept if `margin x deepest + slack <= F`.
const DISTANCE_CULL_MARGIN: f64 = 1.2;
/// Distance culling slack, m (covers the interpolated z-buffer value's excess over the exact
/// ray depth: at most a triangle's size).
const DISTANCE_CULL_SLACK_M: f64 = 0.03;
/// The next frame is culled at `growth x deepest + slack`.
const DISTANCE_CULL_GROWTH: f64 = 1.5;
/// The distance culling never goes below this, m.
const DISTANCE_CULL_MIN_M: f64 = 0.1;

/// Why the camera could not render.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum RenderError {
    /// No graphics adapter of the requested kind exists.
    #[error("render: no graphics adapter for `{wanted}` (found: {found}); install Mesa's llvmpipe (GL via EGL) or lavapipe (`apt-get install mesa-vulkan-drivers`), or set {ADAPTER_ENV}=auto")]
    NoAdapter {
        /// The requested choice.
        wanted: String,
        /// The adapters that were found, if any.
        found: String,
    },
    /// The adapter choice is not one of `auto`, `gl`, `vulkan`.
    #[error("render: adapter choice {value:?} from {source_name} is not one of auto, gl, vulkan")]
    BadAdapterChoice {
        /// The value given.
        value: String,
        /// Where it came from (`ENDOTWIN_ADAPTER` or `camera.adapter`).
        source_name: &'static str,
    },
    /// A camera configuration field is out of range.
    #[error("render: {field}: {reason}")]
    BadCamera {
        /// The field, e.g. `camera.width`.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A light configuration field is out of range.
    #[error("render: {field}: {reason}")]
    BadLights {
        /// The field, e.g. `lights.count`.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The phantom's mesh cannot be drawn.
    #[error("render: phantom {phantom:?} mesh: {reason}")]
    BadMesh {
        /// The phantom's name.
        phantom: String,
        /// What is wrong.
        reason: String,
    },
    /// The camera pose is not finite.
    #[error("render: camera pose is not finite: {0}")]
    BadPose(String),
    /// The adapter refused the device or a resource.
    #[error("render: on adapter {adapter}: {reason}")]
    Device {
        /// The adapter's name and backend.
        adapter: String,
        /// What failed.
        reason: String,
    },
    /// Writing a dataset file failed.
    #[error("render dataset: {path}: {reason}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What failed.
        reason: String,
    },
}

/// Which backend to render with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AdapterChoice {
    /// The best adapter found (hardware GPU first; see [`Renderer::with_adapter`]).
    Auto,
    /// OpenGL (ES) through EGL (llvmpipe on a machine without a GPU).
    Gl,
    /// Vulkan (lavapipe on a machine without a GPU).
    Vulkan,
}

impl AdapterChoice {
    /// Parses `auto`, `gl` or `vulkan` (case-insensitive); `source_name` names the origin in the error.
    pub fn parse(value: &str, source_name: &'static str) -> Result<Self, RenderError> {
        match value.trim().to_ascii_lowercase().as_str() {
            "" | "auto" => Ok(Self::Auto),
            "gl" | "gles" | "opengl" => Ok(Self::Gl),
            "vulkan" | "vk" => Ok(Self::Vulkan),
            _ => Err(RenderError::BadAdapterChoice {
                value: value.into(),
                source_name,
            }),
        }
    }

    /// The choice for a camera: `ENDOTWIN_ADAPTER` if set, else `camera.adapter`.
    pub fn from_env_or(camera: &CameraConfig) -> Result<Self, RenderError> {
        match std::env::var(ADAPTER_ENV) {
            Ok(v) if !v.trim().is_empty() => Self::parse(&v, ADAPTER_ENV),
            _ => Self::parse(&camera.adapter, "camera.adapter"),
        }
    }

    fn backends(self) -> wgpu::Backends {
        match self {
            Self::Auto => wgpu::Backends::GL | wgpu::Backends::VULKAN,
            Self::Gl => wgpu::Backends::GL,
            Self::Vulkan => wgpu::Backends::VULKAN,
        }
    }
}

/// A description of the adapter in use.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AdapterDescription {
    /// The adapter's name (e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`).
    pub name: String,
    /// `gl` or `vulkan`.
    pub backend: String,
    /// `cpu`, `discrete_gpu`, ...
    pub device_type: String,
    /// Driver and driver information.
    pub driver: String,
}

impl std::fmt::Display for AdapterDescription {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}, {})", self.name, self.backend, self.device_type)
    }
}

fn describe(info: &wgpu::AdapterInfo) -> AdapterDescription {
    let backend = match info.backend {
        wgpu::Backend::Gl => "gl".to_string(),
        wgpu::Backend::Vulkan => "vulkan".to_string(),
        b => format!("{b:?}").to_ascii_lowercase(),
    };
    let device_type = match info.device_type {
        wgpu::DeviceType::Cpu => "cpu",
        wgpu::DeviceType::DiscreteGpu => "discrete_gpu",
        wgpu::DeviceType::IntegratedGpu => "integrated_gpu",
        wgpu::DeviceType::VirtualGpu => "virtual_gpu",
        wgpu::DeviceType::Other => "other",
    }
    .to_string();
    AdapterDescription {
        name: info.name.clone(),
        backend,
        device_type,
        driver: format!("{} {}", info.driver, info.driver_info)
            .trim()
            .to_string(),
    }
}

/// Lists the adapters wgpu finds for GL and Vulkan (for `endotwin` diagnostics and tests).
pub fn list_adapters() -> Vec<AdapterDescription> {
    let _lifetime = gpu_access();
    let instance = make_instance(AdapterChoice::Auto);
    pollster::block_on(instance.enumerate_adapters(AdapterChoice::Auto.backends()))
        .iter()
        .map(|a| describe(&a.get_info()))
        .collect()
}

fn make_instance(choice: AdapterChoice) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = choice.backends();
    desc.flags = wgpu::InstanceFlags::empty();
    wgpu::Instance::new(desc)
}

fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let hw = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 1,
        wgpu::DeviceType::Cpu => 0,
    };
    // Tie-break: on a hardware GPU prefer Vulkan; on a software rasteriser prefer GL
    // (llvmpipe through GL measured slightly faster than lavapipe here).
    let vulkan = matches!(info.backend, wgpu::Backend::Vulkan);
    let backend = if hw > 0 {
        vulkan as u8
    } else {
        (!vulkan) as u8
    };
    (hw, backend)
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    /// The RGB8 image the controller sees (with the renderer's intrinsics).
    pub frame: CameraFrame,
    /// Ground truth (sim-only): **ray distance** from the camera centre to the surface along
    /// each pixel's ray, in metres, row-major, top row first; NaN where no surface.
    pub depth_m: Vec<f32>,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    pos: [f32; 3],
    nrm: [f32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Uniforms {
    cam_from_world: [[f32; 4]; 4],
    world_from_cam: [[f32; 4]; 4],
    lens: [f32; 4],
    dist: [f32; 4],
    image: [f32; 4],
    light_a: [f32; 4],
    light_b: [f32; 4],
    material: [f32; 4],
    albedo: [f32; 4],
    noise_seed: [u32; 4],
    lights: [[f32; 4]; lighting::MAX_LIGHTS],
}

const IDENTITY4: [[f32; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// Column-major f32 copy of a 4x4 matrix (WGSL's layout).
fn cols_f32(m: &nalgebra::Matrix4<f64>) -> [[f32; 4]; 4] {
    let mut cols = [[0.0f32; 4]; 4];
    for (c, col) in cols.iter_mut().enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = m[(r, c)] as f32;
        }
    }
    cols
}

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
/// Ray depth as the bits of an f32 in an R32Uint target (R32Float is not renderable on GLES).
const DEPTH_OUT_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Uint;
const ZBUF_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// The geometry pass's shading normal (camera frame; bits of the f32 components, w unused:
/// integer because the GL backend cannot render to 32-bit float targets).
const NORMAL_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Uint;

/// The deepest pixel of a ray-depth image, m; infinite if any pixel has no surface.
fn deepest_m(depth_m: &[f32]) -> f64 {
    depth_m.iter().fold(
        0.0f32,
        |a, &d| if d.is_nan() { f32::INFINITY } else { a.max(d) },
    ) as f64
}

/// The level-of-detail rule for `chunks` seen through `intrinsics`, if asked for (`on`) and if
/// any chunk has coarser levels.
fn lod_rule(
    chunks: &[cull::Chunk],
    intrinsics: &CameraIntrinsics,
    on: bool,
) -> Option<lod::LodRule> {
    (on && chunks.iter().any(|c| !c.levels.is_empty())).then(|| {
        lod::LodRule::new(
            intrinsics.fx.max(intrinsics.fy),
            lens::distortion(intrinsics),
        )
    })
}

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
static GPU_ACCESS: Mutex<()> = Mutex::new(());

fn gpu_access() -> std::sync::MutexGuard<'static, ()> {
    GPU_ACCESS
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A renderer's wgpu objects.
struct Gpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    /// The geometry pass: ray depth and shading normal per pixel.
    pipeline: wgpu::RenderPipeline,
    /// The shading pass: one full-image triangle that lights each pixel once.
    shade_pipeline: wgpu::RenderPipeline,
    bind_group: wgpu::BindGroup,
    /// The geometry pass's outputs as the shading pass's inputs.
    gbuffer_bind_group: wgpu::BindGroup,
    uniform_buf: wgpu::Buffer,
    vertex_buf: wgpu::Buffer,
    index_buf: wgpu::Buffer,
    color_tex: wgpu::Texture,
    depth_tex: wgpu::Texture,
    color_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    zbuf_view: wgpu::TextureView,
    normal_view: wgpu::TextureView,
    readback: wgpu::Buffer,
}

/// The headless camera renderer for one phantom.
pub struct Renderer {
    /// Every wgpu object, dropped under [`GPU_ACCESS`] (see there).
    gpu: ManuallyDrop<Gpu>,
    /// Triangles of the phantom's mesh (the index buffer holds the coarse levels after them).
    mesh_triangles: usize,
    /// Triangles drawn for the last frame.
    last_drawn: usize,
    /// The distance culling of the next frame, m (see the module doc).
    far_cull_m: f64,
    /// Frames drawn twice.
    redraws: u64,
    chunks: Vec<cull::Chunk>,
    /// The level-of-detail rule (`None`: the exact mesh everywhere).
    lod: Option<lod::LodRule>,
    theta_clip: f64,
    color_row_bytes: u32,
    depth_offset: u64,
    intrinsics: CameraIntrinsics,
    /// The camera's round field of view ([`lens::apply_fov_mask`]), if any.
    fov_mask_radius_frac: Option<f64>,
    uniforms: Uniforms,
    adapter: AdapterDescription,
    errors: Arc<Mutex<Vec<String>>>,
}

impl Drop for Renderer {
    fn drop(&mut self) {
        let _lifetime = gpu_access();
        // SAFETY: `gpu` is dropped exactly once, here, and never used again: `self` is being
        // dropped and no other method runs after `drop`.
        unsafe { ManuallyDrop::drop(&mut self.gpu) };
    }
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("adapter", &self.adapter)
            .field("intrinsics", &self.intrinsics)
            .field("triangles", &self.mesh_triangles)
            .finish()
    }
}

fn align_up(v: u32, a: u32) -> u32 {
    v.div_ceil(a) * a
}

/// Area-weighted vertex normals of a mesh (inward for a phantom), as f32.
fn vertex_normals(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut acc = vec![[0.0f64; 3]; vertices.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| vertices[i as usize]);
        let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        for &i in t {
            for k in 0..3 {
                acc[i as usize][k] += n[k];
            }
        }
    }
    acc.iter()
        .map(|n| {
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if l > 0.0 {
                [(n[0] / l) as f32, (n[1] / l) as f32, (n[2] / l) as f32]
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

fn check_mesh(phantom: &Phantom) -> Result<(), RenderError> {
    let bad = |reason: String| {
        Err(RenderError::BadMesh {
            phantom: phantom.name.clone(),
            reason,
        })
    };
    let m = &phantom.mesh;
    if m.triangles.is_empty() || m.vertices.len() < 3 {
        return bad(format!(
            "{} vertices and {} triangles: nothing to draw",
            m.vertices.len(),
            m.triangles.len()
        ));
    }
    if let Some(i) = m
        .vertices
        .iter()
        .position(|v| v.iter().any(|c| !c.is_finite()))
    {
        return bad(format!("vertex {i} is not finite: {:?}", m.vertices[i]));
    }
    let n = m.vertices.len() as u32;
    if let Some(i) = m.triangles.iter().position(|t| t.iter().any(|&k| k >= n)) {
        return bad(format!(
            "triangle {i} {:?} indexes past the {n} vertices",
            m.triangles[i]
        ));
    }
    Ok(())
}

impl Renderer {
    /// A renderer for `phantom` with the adapter chosen by `ENDOTWIN_ADAPTER` or `camera.adapter`.
    pub fn new(
        phantom: &Phantom,
        camera: &CameraConfig,
        lights: &LightConfig,
    ) -> Result<Renderer, RenderError> {
        let choice = AdapterChoice::from_env_or(camera)?;
        Self::with_adapter(phantom, camera, lights, choice)
    }

    /// A renderer with an explicit adapter choice (ignores the environment variable).
    /// Among the adapters of the chosen backends it takes a hardware GPU first (discrete,
    /// integrated, virtual), Vulkan before GL on a GPU, GL before Vulkan on a CPU rasteriser.
    pub fn with_adapter(
        phantom: &Phantom,
        camera: &CameraConfig,
        lights: &LightConfig,
        choice: AdapterChoice,
    ) -> Result<Renderer, RenderError> {
        // Every wgpu object `build` makes, kept or dropped on an error, is made and dropped
        // under the lock (see `GPU_ACCESS`); a renderer dropped after it is released takes it
        // again in `Drop`.
        let r = {
            let _gpu = gpu_access();
            Self::build(phantom, camera, lights, choice)?
        };
        r.take_errors()?;
        Ok(r)
    }

    /// [`Renderer::with_adapter`]'s work, under [`GPU_ACCESS`].
    fn build(
        phantom: &Phantom,
        camera: &CameraConfig,
        lights: &LightConfig,
        choice: AdapterChoice,
    ) -> Result<Renderer, RenderError> {
        let intrinsics = lens::intrinsics_from_config(camera)?;
        let tip = lighting::tip_lights(lights)?;
        check_mesh(phantom)?;

        let instance = make_instance(choice);
        let mut adapters = pollster::block_on(instance.enumerate_adapters(choice.backends()));
        let found: Vec<String> = adapters
            .iter()
            .map(|a| describe(&a.get_info()).to_string())
            .collect();
        tracing::debug!(?choice, adapters = ?found, "render: adapters found");
        // Best first; stable order otherwise, so the choice is reproducible.
        adapters.sort_by_key(|a| std::cmp::Reverse(rank(&a.get_info())));
        let Some(adapter) = adapters.into_iter().next() else {
            let wanted = format!("{choice:?}").to_ascii_lowercase();
            return Err(RenderError::NoAdapter {
                wanted,
                found: if found.is_empty() {
                    "none".into()
                } else {
                    found.join("; ")
                },
            });
        };
        let adapter_desc = describe(&adapter.get_info());
        tracing::info!(adapter = %adapter_desc, ?choice, "render: using adapter");
        let dev_err = |reason: String| RenderError::Device {
            adapter: adapter_desc.to_string(),
            reason,
        };

        let limits = adapter.limits();
        let side_limit = limits.max_texture_dimension_2d;
        if camera.width > side_limit || camera.height > side_limit {
            return Err(RenderError::BadCamera {
                field: "camera.width",
                reason: format!(
                    "{}x{} exceeds the adapter's {side_limit} px texture limit",
                    camera.width, camera.height
                ),
            });
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("endotwin camera"),
            required_features: wgpu::Features::empty(),
            required_limits: limits,
            memory_hints: wgpu::MemoryHints::Performance,
            ..Default::default()
        }))
        .map_err(|e| dev_err(format!("request_device: {e}")))?;
        let errors = Arc::new(Mutex::new(Vec::new()));
        {
            let errors = errors.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                if let Ok(mut v) = errors.lock() {
                    v.push(e.to_string());
                }
            }));
        }

        // Geometry.
        let normals = vertex_normals(&phantom.mesh.vertices, &phantom.mesh.triangles);
        let verts: Vec<Vertex> = phantom
            .mesh
            .vertices
            .iter()
            .zip(&normals)
            .map(|(p, n)| Vertex {
                pos: [p[0] as f32, p[1] as f32, p[2] as f32],
                nrm: *n,
            })
            .collect();
        // Chunks for culling, with coarser levels when the mesh is a ring sweep (see `lod`); the
        // coarse triangles follow the mesh's own in the index buffer.
        let (chunks, coarse) =
            match lod::detect(&phantom.mesh.triangles, phantom.mesh.vertices.len()) {
                Some(layout) => {
                    let (mut chunks, coarse) = lod::ring_chunks(
                        &phantom.mesh.vertices,
                        &normals,
                        &layout,
                        phantom.mesh.triangles.len(),
                    );
                    let tail = layout.sweep_triangles();
                    for mut c in cull::chunks(
                        &phantom.mesh.vertices,
                        &phantom.mesh.triangles[tail..],
                        cull::CHUNK_TRIANGLES,
                    ) {
                        c.triangles =
                            c.triangles.start + tail as u32..c.triangles.end + tail as u32;
                        chunks.push(c);
                    }
                    (chunks, coarse)
                }
                None => (
                    cull::chunks(
                        &phantom.mesh.vertices,
                        &phantom.mesh.triangles,
                        cull::CHUNK_TRIANGLES,
                    ),
                    Vec::new(),
                ),
            };
        let indices: Vec<u32> = phantom
            .mesh
            .triangles
            .iter()
            .chain(&coarse)
            .flatten()
            .copied()
            .collect();
        let vertex_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("phantom vertices"),
            contents: bytemuck::cast_slice(&verts),
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        });
        let index_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("phantom indices"),
            contents: bytemuck::cast_slice(&indices),
            usage: wgpu::BufferUsages::INDEX,
        });

        // Uniforms (all but the pose and noise seed are fixed).
        let mat = texture::material_params(phantom.material);
        let rho_corner = ((intrinsics.width as f64 * 0.5).powi(2)
            + (intrinsics.height as f64 * 0.5).powi(2))
        .sqrt();
        let theta_corner = lens::corner_theta(&intrinsics).unwrap_or(std::f64::consts::FRAC_PI_2);
        let theta_clip = (theta_corner + 0.35).min(0.9 * std::f64::consts::PI);
        let k = lens::distortion(&intrinsics);
        let mut light_pos = [[0.0f32; 4]; lighting::MAX_LIGHTS];
        for (dst, p) in light_pos.iter_mut().zip(&tip.positions_m) {
            *dst = [p[0] as f32, p[1] as f32, p[2] as f32, 1.0];
        }
        let uniforms = Uniforms {
            cam_from_world: IDENTITY4,
            world_from_cam: IDENTITY4,
            lens: [
                intrinsics.fx as f32,
                intrinsics.fy as f32,
                intrinsics.cx as f32,
                intrinsics.cy as f32,
            ],
            dist: [k[0] as f32, k[1] as f32, k[2] as f32, k[3] as f32],
            image: [
                intrinsics.width as f32,
                intrinsics.height as f32,
                theta_clip as f32,
                FAR_M as f32,
            ],
            light_a: [
                tip.positions_m.len() as f32,
                tip.i0 as f32,
                lights.specular as f32,
                lights.shininess as f32,
            ],
            light_b: [
                lights.vignetting as f32,
                (camera.noise_std / 255.0) as f32,
                rho_corner as f32,
                0.0,
            ],
            material: [mat.kind as f32, mat.frequency_per_m, 0.0, 0.0],
            albedo: [mat.albedo[0], mat.albedo[1], mat.albedo[2], 1.0],
            noise_seed: [0; 4],
            lights: light_pos,
        };
        let uniform_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("camera uniforms"),
            contents: bytemuck::bytes_of(&uniforms),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("scene.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("scene.wgsl").into()),
        });
        let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("camera bgl"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("camera bg"),
            layout: &bgl,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: uniform_buf.as_entire_binding(),
            }],
        });
        let gbl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("camera gbuffer bgl"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Uint,
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Uint,
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("camera geometry layout"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let shade_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("camera shading layout"),
            bind_group_layouts: &[Some(&bgl), Some(&gbl)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("camera geometry pipeline"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
                })],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                // Back faces are culled: every phantom's triangles face into the lumen (the
                // builtin sweeps by construction, mesh files by `mesh_io::orient_inward`), and
                // from a lens inside a closed lumen a ray meets a front face first. See
                // "Back-face culling" in the module doc for what it changes and saves.
                cull_mode: Some(wgpu::Face::Back),
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: ZBUF_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_geometry"),
                compilation_options: Default::default(),
                targets: &[
                    Some(wgpu::ColorTargetState {
                        format: DEPTH_OUT_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    }),
                    Some(wgpu::ColorTargetState {
                        format: NORMAL_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    }),
                ],
            }),
            multiview_mask: None,
            cache: None,
        });
        let shade_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("camera shading pipeline"),
            layout: Some(&shade_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_fullscreen"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: None,
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_shade"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: COLOR_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });

        let size = wgpu::Extent3d {
            width: camera.width,
            height: camera.height,
            depth_or_array_layers: 1,
        };
        let tex = |label, format, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let out_usage = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
        let color_tex = tex("camera colour", COLOR_FORMAT, out_usage);
        let depth_tex = tex(
            "camera ray depth",
            DEPTH_OUT_FORMAT,
            out_usage | wgpu::TextureUsages::TEXTURE_BINDING,
        );
        let normal_tex = tex(
            "camera shading normal",
            NORMAL_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
        );
        let depth_view = depth_tex.create_view(&Default::default());
        let normal_view = normal_tex.create_view(&Default::default());
        let gbuffer_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("camera gbuffer bg"),
            layout: &gbl,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&depth_view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&normal_view),
                },
            ],
        });
        let zbuf = tex(
            "camera z-buffer",
            ZBUF_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        let row = align_up(camera.width * 4, wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let plane = row as u64 * camera.height as u64;
        let depth_offset = plane.div_ceil(256) * 256;
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("camera readback"),
            size: depth_offset + plane,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let gpu = Gpu {
            color_view: color_tex.create_view(&Default::default()),
            depth_view,
            normal_view,
            zbuf_view: zbuf.create_view(&Default::default()),
            device,
            queue,
            pipeline,
            shade_pipeline,
            bind_group,
            gbuffer_bind_group,
            uniform_buf,
            vertex_buf,
            index_buf,
            color_tex,
            depth_tex,
            readback,
        };
        let r = Renderer {
            gpu: ManuallyDrop::new(gpu),
            mesh_triangles: phantom.mesh.triangles.len(),
            last_drawn: 0,
            far_cull_m: FAR_M,
            redraws: 0,
            lod: lod_rule(&chunks, &intrinsics, camera.level_of_detail),
            chunks,
            theta_clip,
            color_row_bytes: row,
            depth_offset,
            intrinsics,
            fov_mask_radius_frac: camera.fov_mask_radius_frac,
            uniforms,
            adapter: adapter_desc,
            errors,
        };
        Ok(r)
    }

    fn take_errors(&self) -> Result<(), RenderError> {
        let mut v = self.errors.lock().map_err(|_| RenderError::Device {
            adapter: self.adapter.to_string(),
            reason: "error log poisoned".into(),
        })?;
        if v.is_empty() {
            return Ok(());
        }
        let reason = v.join("; ");
        v.clear();
        Err(RenderError::Device {
            adapter: self.adapter.to_string(),
            reason,
        })
    }

    /// Moves the phantom's vertices (a deformed wall, see [`crate::tissue`]): `vertices` are the
    /// new positions of the mesh's vertices, `triangles` the mesh's triangles (unchanged). The
    /// normals and the culling spheres are recomputed; the level-of-detail levels, built for the
    /// rest shape, are dropped (every frame is then drawn from the exact, deformed mesh), so
    /// the colour and the true depth are those of the deformed wall.
    pub fn set_vertices(
        &mut self,
        vertices: &[[f64; 3]],
        triangles: &[[u32; 3]],
    ) -> Result<(), RenderError> {
        if triangles.len() != self.mesh_triangles
            || vertices.iter().any(|v| v.iter().any(|c| !c.is_finite()))
            || triangles
                .iter()
                .flatten()
                .any(|&i| i as usize >= vertices.len())
        {
            return Err(RenderError::BadMesh {
                phantom: "deformed wall".into(),
                reason: "vertex update does not match the mesh".into(),
            });
        }
        let normals = vertex_normals(vertices, triangles);
        let verts: Vec<Vertex> = vertices
            .iter()
            .zip(&normals)
            .map(|(p, n)| Vertex {
                pos: [p[0] as f32, p[1] as f32, p[2] as f32],
                nrm: *n,
            })
            .collect();
        let bytes: &[u8] = bytemuck::cast_slice(&verts);
        if bytes.len() as u64 > self.gpu.vertex_buf.size() {
            return Err(RenderError::BadMesh {
                phantom: "deformed wall".into(),
                reason: "more vertices than the mesh".into(),
            });
        }
        self.chunks = cull::chunks(vertices, triangles, cull::CHUNK_TRIANGLES);
        self.lod = None;
        let _gpu = gpu_access();
        self.gpu.queue.write_buffer(&self.gpu.vertex_buf, 0, bytes);
        Ok(())
    }

    /// The camera's calibration (equidistant fisheye, the model the renderer projects with).
    pub fn intrinsics(&self) -> CameraIntrinsics {
        self.intrinsics.clone()
    }

    /// The adapter in use.
    pub fn adapter(&self) -> &AdapterDescription {
        &self.adapter
    }

    /// Number of triangles of the phantom's mesh.
    pub fn triangles(&self) -> usize {
        self.mesh_triangles
    }

    /// Triangles drawn for the last frame (after culling and level of detail).
    pub fn last_drawn_triangles(&self) -> usize {
        self.last_drawn
    }

    /// Whether distant chunks may be drawn coarser (see [`lod`]; it applies to ring-sweep
    /// phantoms only; the initial setting is [`CameraConfig::level_of_detail`]). Off, every
    /// frame is drawn from the exact mesh.
    pub fn set_level_of_detail(&mut self, on: bool) {
        self.lod = lod_rule(&self.chunks, &self.intrinsics, on);
    }

    /// Renders the view from `world_from_camera` (OpenCV camera axes: x right, y down, z
    /// forward), stamps the frame with `stamp`, and reads colour and ray depth back to the CPU.
    /// Draws exactly one `u64` from `rng` (the frame's sensor-noise seed), noise or not.
    pub fn render(
        &mut self,
        world_from_camera: &Isometry3<f64>,
        stamp: Stamp,
        rng: &mut SimRng,
    ) -> Result<RenderedFrame, RenderError> {
        let _gpu = gpu_access();
        let m = world_from_camera.inverse().to_homogeneous();
        if m.iter().any(|v| !v.is_finite()) {
            return Err(RenderError::BadPose(format!("{world_from_camera:?}")));
        }
        let seed = rng.next_u64();
        self.uniforms.cam_from_world = cols_f32(&m);
        self.uniforms.world_from_cam = cols_f32(&world_from_camera.to_homogeneous());
        self.uniforms.noise_seed = [seed as u32, (seed >> 32) as u32, stamp.seq as u32, 0];
        self.gpu
            .queue
            .write_buffer(&self.gpu.uniform_buf, 0, bytemuck::bytes_of(&self.uniforms));

        // Draw only what lies within `far_cull_m`; the frame is exact if every pixel's surface
        // is well inside that distance (see "Distance culling" in the module doc), else it is
        // drawn again with nothing left out.
        let far = self.far_cull_m;
        let (mut rgb, mut depth_m) = self.draw_and_read(world_from_camera, far)?;
        let mut deepest = deepest_m(&depth_m);
        let needed_m = deepest * DISTANCE_CULL_MARGIN + DISTANCE_CULL_SLACK_M;
        if far < FAR_M && (needed_m.is_nan() || needed_m > far) {
            (rgb, depth_m) = self.draw_and_read(world_from_camera, FAR_M)?;
            deepest = deepest_m(&depth_m);
            self.redraws += 1;
        }
        // The next frame's distance: room for the view to open up by half.
        self.far_cull_m = if deepest.is_finite() {
            (DISTANCE_CULL_GROWTH * deepest + DISTANCE_CULL_SLACK_M)
                .clamp(DISTANCE_CULL_MIN_M, FAR_M)
        } else {
            FAR_M
        };
        let (w, h) = (self.intrinsics.width, self.intrinsics.height);
        if let Some(frac) = self.fov_mask_radius_frac {
            lens::apply_fov_mask(&mut rgb, &mut depth_m, w, h, frac);
        }
        Ok(RenderedFrame {
            frame: CameraFrame {
                stamp,
                width: w,
                height: h,
                rgb,
                intrinsics: self.intrinsics.clone(),
            },
            depth_m,
        })
    }

    /// Frames drawn twice so far because the distance-culled draw reached its limit.
    pub fn redraws(&self) -> u64 {
        self.redraws
    }

    /// One draw of the chunks that can reach the image within `far_m` of the lens, and the
    /// read-back of colour (RGB8) and ray depth (m, NaN = no surface).
    fn draw_and_read(
        &mut self,
        world_from_camera: &Isometry3<f64>,
        far_m: f64,
    ) -> Result<(Vec<u8>, Vec<f32>), RenderError> {
        let mut enc = self
            .gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("camera frame"),
            });
        // Every target clears to zero (black; ray depth bits 0.0 = no surface).
        let clear = |view| {
            Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                    store: wgpu::StoreOp::Store,
                },
            })
        };
        {
            // Geometry: ray depth clears to the bits of 0.0 (no surface), the normal to zero.
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("camera geometry pass"),
                color_attachments: &[clear(&self.gpu.depth_view), clear(&self.gpu.normal_view)],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.gpu.zbuf_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.gpu.pipeline);
            pass.set_bind_group(0, &self.gpu.bind_group, &[]);
            pass.set_vertex_buffer(0, self.gpu.vertex_buf.slice(..));
            pass.set_index_buffer(self.gpu.index_buf.slice(..), wgpu::IndexFormat::Uint32);
            // Only the chunks that can reach the image (exact: see `cull`).
            self.last_drawn = 0;
            for r in cull::visible_ranges(
                &self.chunks,
                world_from_camera,
                self.theta_clip,
                far_m,
                self.lod.as_ref(),
            ) {
                self.last_drawn += r.len();
                pass.draw_indexed(3 * r.start..3 * r.end, 0, 0..1);
            }
        }
        {
            // Shading: each pixel once, from the geometry pass's depth and normal (black where
            // no surface).
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("camera shading pass"),
                color_attachments: &[clear(&self.gpu.color_view)],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.gpu.shade_pipeline);
            pass.set_bind_group(0, &self.gpu.bind_group, &[]);
            pass.set_bind_group(1, &self.gpu.gbuffer_bind_group, &[]);
            pass.draw(0..3, 0..1);
        }
        let (w, h) = (self.intrinsics.width, self.intrinsics.height);
        let size = wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: 1,
        };
        for (tex, offset) in [
            (&self.gpu.color_tex, 0u64),
            (&self.gpu.depth_tex, self.depth_offset),
        ] {
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: tex,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.gpu.readback,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset,
                        bytes_per_row: Some(self.color_row_bytes),
                        rows_per_image: Some(h),
                    },
                },
                size,
            );
        }
        self.gpu.queue.submit([enc.finish()]);
        let slot: Arc<Mutex<Option<Result<(), wgpu::BufferAsyncError>>>> =
            Arc::new(Mutex::new(None));
        {
            let slot = slot.clone();
            self.gpu
                .readback
                .map_async(wgpu::MapMode::Read, .., move |r| {
                    if let Ok(mut s) = slot.lock() {
                        *s = Some(r);
                    }
                });
        }
        let dev_err = |reason: String| RenderError::Device {
            adapter: self.adapter.to_string(),
            reason,
        };
        self.gpu
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| dev_err(format!("poll: {e}")))?;
        let mapped = slot
            .lock()
            .map_err(|_| dev_err("map slot poisoned".into()))?
            .take();
        match mapped {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(dev_err(format!("read-back map failed: {e}"))),
            None => return Err(dev_err("read-back map did not complete".into())),
        }
        let n = (w * h) as usize;
        let mut rgb = Vec::with_capacity(3 * n);
        let mut depth_m = Vec::with_capacity(n);
        {
            let view = self
                .gpu
                .readback
                .get_mapped_range(..)
                .map_err(|e| dev_err(format!("read-back view: {e}")))?;
            let row = self.color_row_bytes as usize;
            for y in 0..h as usize {
                let line = &view[y * row..y * row + 4 * w as usize];
                for px in line.chunks_exact(4) {
                    rgb.extend_from_slice(&px[..3]);
                }
                let off = self.depth_offset as usize + y * row;
                let dline = &view[off..off + 4 * w as usize];
                for b in dline.chunks_exact(4) {
                    let t = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                    depth_m.push(if t > 0.0 { t } else { f32::NAN });
                }
            }
        }
        self.gpu.readback.unmap();
        self.take_errors()?;
        Ok((rgb, depth_m))
    }
}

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
        level_of_detail: r.lod.is_some(),
        redraw_fraction: r.redraws() as f64 / (n + 3).max(1) as f64,
        adapter: r.adapter().clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adapter_choice_parses_and_names_its_source() {
        assert_eq!(
            AdapterChoice::parse("GL", "camera.adapter").unwrap(),
            AdapterChoice::Gl
        );
        assert_eq!(
            AdapterChoice::parse("vulkan", "camera.adapter").unwrap(),
            AdapterChoice::Vulkan
        );
        assert_eq!(
            AdapterChoice::parse("", "camera.adapter").unwrap(),
            AdapterChoice::Auto
        );
        let e = AdapterChoice::parse("metal", ADAPTER_ENV)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ENDOTWIN_ADAPTER") && e.contains("metal"), "{e}");
    }

    #[test]
    fn bad_mesh_is_reported_not_panicked() {
        let mut p = testmesh::straight_closed_tube(
            0.02,
            0.0,
            0.1,
            8,
            0.02,
            crate::config::Material::Silicone,
        );
        p.mesh.triangles.push([0, 1, 99_999]);
        let e = Renderer::with_adapter(
            &p,
            &CameraConfig::default(),
            &LightConfig::default(),
            AdapterChoice::Auto,
        )
        .unwrap_err();
        assert!(e.to_string().contains("indexes past"), "{e}");
    }
}
