//! Flythrough dataset export (`endotwin render SCENARIO --frames N --out DIR`).
//!
//! The camera flies along the phantom's centreline from entry to far end, at evenly spaced
//! arc lengths, with a seeded random lateral offset (up to [`MAX_OFFSET_FRACTION`] of the
//! local lumen radius), a random view direction (up to [`MAX_TILT_DEG`] off the centreline's
//! tangent) and a random roll about the view axis. Written to `DIR`:
//!
//! * `rgb/NNNNN.png`: the RGB8 camera image.
//! * `depth/NNNNN.png`: 16-bit greyscale PNG of the **ray distance** (not z-depth) in units of
//!   0.1 mm (value = round(distance / 1e-4 m)), 0 = no surface; ranges beyond 6.5535 m saturate.
//! * `frames.jsonl`: one JSON object per frame: `index`, `stamp`, `rgb`, `depth` (relative
//!   paths), `depth_unit_m` (1e-4), `depth_kind` (`ray_distance`), `centreline_s_m`,
//!   `world_from_camera` (`translation_m`, `rotation_xyzw` quaternion, `matrix` 4x4
//!   row-major), `camera_convention` (OpenCV: x right, y down, z forward), `intrinsics` (the
//!   hal `CameraIntrinsics`, fisheye) and `distortion` (`equidistant_fisheye` with k1..k4).
//! * `summary.json`: the [`DatasetSummary`].
//!
//! With `--randomize` ([`export_randomized`]) the appearance changes every
//! [`APPEARANCE_CHUNK`] frames, drawn from the stream `dataset.appearance`: light count,
//! offset, intensity, specular weight and exponent, vignetting, the surface material
//! (silicone or textured mucosa) and the sensor noise; each frame's line in `frames.jsonl`
//! then carries an `appearance` object with the values used.
//!
//! With the pose and intrinsics, a pixel (u, v) with depth d is the world point
//! `world_from_camera * (d * unproject(u + 0.5, v + 0.5))` (pixel centres), which lies on the
//! mesh `endotwin phantom export` writes.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use endotwin_hal::Stamp;
use serde::Serialize;

use crate::config::{CameraConfig, LightConfig, Material};
use crate::phantom::Phantom;
pub use crate::render::flythrough::{centreline_poses, FlyPose, MAX_OFFSET_FRACTION, MAX_TILT_DEG};
use crate::render::{lens, AdapterDescription, RenderError, Renderer};
use crate::rng::SimRng;

/// Depth PNG unit, in metres (0.1 mm).
pub const DEPTH_UNIT_M: f64 = 1e-4;

/// Frames rendered with one randomised appearance before the next is drawn.
pub const APPEARANCE_CHUNK: usize = 16;

/// The randomised appearance of a chunk of frames (see [`export_randomized`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Appearance {
    /// The tip lights.
    pub lights: LightConfig,
    /// The surface material.
    pub material: Material,
    /// Sensor noise standard deviation (8-bit levels).
    pub noise_std: f64,
}

/// Draws one appearance: lights, material and noise, around the scenario's `lights`.
pub fn random_appearance(lights: &LightConfig, rng: &mut SimRng) -> Appearance {
    let count = 1 + (rng.uniform() * 4.0).floor().min(3.0) as u32;
    let l = LightConfig {
        count,
        offset_m: rng.range(0.002, 0.006),
        intensity: lights.intensity * rng.range(0.5, 1.8),
        specular: rng.range(0.0, 0.7),
        shininess: rng.range(10.0, 80.0),
        vignetting: rng.range(0.0, 0.6),
    };
    let material = if rng.uniform() < 0.5 {
        Material::Silicone
    } else {
        Material::Mucosa
    };
    Appearance {
        lights: l,
        material,
        noise_std: rng.range(0.0, 3.0),
    }
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetSummary {
    /// Frames written.
    pub frames: usize,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The output directory.
    pub out: PathBuf,
    /// The phantom's name.
    pub phantom: String,
    /// The seed of the poses and the sensor noise.
    pub seed: u64,
    /// How depth is stored: `png16`, unit 0.1 mm, ray distance, 0 = no surface.
    pub depth_encoding: String,
    /// The adapter that rendered.
    pub adapter: AdapterDescription,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> RenderError {
    RenderError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

#[derive(Serialize)]
struct PoseJson {
    translation_m: [f64; 3],
    rotation_xyzw: [f64; 4],
    matrix: [[f64; 4]; 4],
}

#[derive(Serialize)]
struct DistortionJson {
    model: &'static str,
    k: [f64; 4],
}

#[derive(Serialize)]
struct FrameJson<'a> {
    index: usize,
    stamp: Stamp,
    rgb: String,
    depth: String,
    depth_unit_m: f64,
    depth_kind: &'static str,
    centreline_s_m: f64,
    world_from_camera: PoseJson,
    camera_convention: &'static str,
    intrinsics: &'a endotwin_hal::CameraIntrinsics,
    distortion: DistortionJson,
    #[serde(skip_serializing_if = "Option::is_none")]
    appearance: Option<&'a Appearance>,
}

fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), RenderError> {
    let file = fs::File::create(path).map_err(|e| io_err(path, e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(color);
    enc.set_depth(depth);
    let mut w = enc.write_header().map_err(|e| io_err(path, e))?;
    w.write_image_data(data).map_err(|e| io_err(path, e))?;
    w.finish().map_err(|e| io_err(path, e))
}

/// Encodes ray distances (metres, NaN = none) as big-endian 16-bit samples in 0.1 mm.
pub fn encode_depth_png16(depth_m: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(2 * depth_m.len());
    for &d in depth_m {
        let v = if d.is_finite() && d > 0.0 {
            (d as f64 / DEPTH_UNIT_M).round().clamp(1.0, 65535.0) as u16
        } else {
            0
        };
        out.extend_from_slice(&v.to_be_bytes());
    }
    out
}

/// Renders `frames` flythrough frames of `phantom` and writes them under `out` (see the module
/// docs for the layout). Poses use the stream `dataset.poses`, sensor noise `camera.noise`,
/// both forked from `seed`.
pub fn export(
    phantom: &Phantom,
    camera: &CameraConfig,
    lights: &LightConfig,
    frames: usize,
    seed: u64,
    out: &Path,
) -> Result<DatasetSummary, RenderError> {
    export_inner(phantom, camera, lights, frames, seed, out, false)
}

/// Like [`export`], with the appearance (lights, material, noise) redrawn every
/// [`APPEARANCE_CHUNK`] frames from the stream `dataset.appearance` (training data for VDEN).
pub fn export_randomized(
    phantom: &Phantom,
    camera: &CameraConfig,
    lights: &LightConfig,
    frames: usize,
    seed: u64,
    out: &Path,
) -> Result<DatasetSummary, RenderError> {
    export_inner(phantom, camera, lights, frames, seed, out, true)
}

fn export_inner(
    phantom: &Phantom,
    camera: &CameraConfig,
    lights: &LightConfig,
    frames: usize,
    seed: u64,
    out: &Path,
    randomize: bool,
) -> Result<DatasetSummary, RenderError> {
    lens::intrinsics_from_config(camera)?;
    let root = SimRng::new(seed);
    let mut pose_rng = root.fork("dataset.poses");
    let mut noise_rng = root.fork("camera.noise");
    let mut look_rng = root.fork("dataset.appearance");
    let poses = centreline_poses(phantom, frames, Some(&mut pose_rng))?;
    let mut renderer = Renderer::new(phantom, camera, lights)?;
    let mut appearance: Option<Appearance> = None;
    let (rgb_dir, depth_dir) = (out.join("rgb"), out.join("depth"));
    for d in [&rgb_dir, &depth_dir] {
        fs::create_dir_all(d).map_err(|e| io_err(d, e))?;
    }
    let jsonl_path = out.join("frames.jsonl");
    let mut jsonl =
        std::io::BufWriter::new(fs::File::create(&jsonl_path).map_err(|e| io_err(&jsonl_path, e))?);
    let period_ns = Stamp::ns_from_seconds(1.0 / camera.fps.max(1e-6));
    for (i, pose) in poses.iter().enumerate() {
        if randomize && i % APPEARANCE_CHUNK == 0 {
            let a = random_appearance(lights, &mut look_rng);
            let mut p = phantom.clone();
            p.material = a.material;
            renderer = Renderer::new(
                &p,
                &CameraConfig {
                    noise_std: a.noise_std,
                    ..camera.clone()
                },
                &a.lights,
            )?;
            appearance = Some(a);
        }
        let stamp = Stamp::new(i as u64 * period_ns, i as u64);
        let f = renderer.render(&pose.world_from_camera, stamp, &mut noise_rng)?;
        let (rgb_rel, depth_rel) = (format!("rgb/{i:05}.png"), format!("depth/{i:05}.png"));
        write_png(
            &out.join(&rgb_rel),
            f.frame.width,
            f.frame.height,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            &f.frame.rgb,
        )?;
        write_png(
            &out.join(&depth_rel),
            f.frame.width,
            f.frame.height,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &encode_depth_png16(&f.depth_m),
        )?;
        let iso = &pose.world_from_camera;
        let q = iso.rotation.quaternion();
        let m = iso.to_homogeneous();
        let mut matrix = [[0.0; 4]; 4];
        for (r, row) in matrix.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = m[(r, c)];
            }
        }
        let rec = FrameJson {
            index: i,
            stamp,
            rgb: rgb_rel,
            depth: depth_rel,
            depth_unit_m: DEPTH_UNIT_M,
            depth_kind: "ray_distance",
            centreline_s_m: pose.s_m,
            world_from_camera: PoseJson {
                translation_m: iso.translation.vector.into(),
                rotation_xyzw: [q.i, q.j, q.k, q.w],
                matrix,
            },
            camera_convention:
                "opencv: x right, y down, z forward; pixel centres at (i + 0.5, j + 0.5)",
            intrinsics: &f.frame.intrinsics,
            distortion: DistortionJson {
                model: "equidistant_fisheye",
                k: lens::distortion(&f.frame.intrinsics),
            },
            appearance: appearance.as_ref(),
        };
        let line = serde_json::to_string(&rec).map_err(|e| io_err(&jsonl_path, e))?;
        writeln!(jsonl, "{line}").map_err(|e| io_err(&jsonl_path, e))?;
    }
    jsonl.flush().map_err(|e| io_err(&jsonl_path, e))?;
    let summary = DatasetSummary {
        frames: poses.len(),
        width: camera.width,
        height: camera.height,
        out: out.to_path_buf(),
        phantom: phantom.name.clone(),
        seed,
        depth_encoding: "png16: ray distance in units of 0.1 mm (1e-4 m), 0 = no surface".into(),
        adapter: renderer.adapter().clone(),
    };
    let sp = out.join("summary.json");
    fs::write(
        &sp,
        serde_json::to_string_pretty(&summary).map_err(|e| io_err(&sp, e))?,
    )
    .map_err(|e| io_err(&sp, e))?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_png_encoding() {
        let v = encode_depth_png16(&[0.0123, f32::NAN, 10.0]);
        assert_eq!(u16::from_be_bytes([v[0], v[1]]), 123);
        assert_eq!(u16::from_be_bytes([v[2], v[3]]), 0);
        assert_eq!(u16::from_be_bytes([v[4], v[5]]), 65535);
    }
}
