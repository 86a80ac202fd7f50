//! The shaders' uniforms: lens, image, lights, material and noise, and the pose of each frame.

use endotwin_hal::CameraIntrinsics;

use super::distance_cull::FAR_M;
use super::{lens, lighting, texture};
use crate::config::{CameraConfig, LightConfig, Material};

/// The shaders' uniform block (`scene.wgsl`'s layout): all but the pose and the noise seed are
/// fixed when the renderer is built.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct Uniforms {
    pub(super) cam_from_world: [[f32; 4]; 4],
    pub(super) world_from_cam: [[f32; 4]; 4],
    lens: [f32; 4],
    dist: [f32; 4],
    image: [f32; 4],
    light_a: [f32; 4],
    light_b: [f32; 4],
    material: [f32; 4],
    albedo: [f32; 4],
    pub(super) noise_seed: [u32; 4],
    lights: [[f32; 4]; lighting::MAX_LIGHTS],
}

const IDENTITY4: [[f32; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// Column-major f32 copy of a 4x4 matrix (WGSL's layout).
pub(super) fn cols_f32(m: &nalgebra::Matrix4<f64>) -> [[f32; 4]; 4] {
    let mut cols = [[0.0f32; 4]; 4];
    for (c, col) in cols.iter_mut().enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = m[(r, c)] as f32;
        }
    }
    cols
}

/// The uniforms of a camera (identity pose, zero noise seed) and the clip angle of its
/// fisheye, rad (a little past the image corner's ray).
pub(super) fn initial(
    intrinsics: &CameraIntrinsics,
    tip: &lighting::TipLights,
    lights: &LightConfig,
    camera: &CameraConfig,
    material: Material,
) -> (Uniforms, f64) {
    let mat = texture::material_params(material);
    let rho_corner =
        ((intrinsics.width as f64 * 0.5).powi(2) + (intrinsics.height as f64 * 0.5).powi(2)).sqrt();
    let theta_corner = lens::corner_theta(intrinsics).unwrap_or(std::f64::consts::FRAC_PI_2);
    let theta_clip = (theta_corner + 0.35).min(0.9 * std::f64::consts::PI);
    let k = lens::distortion(intrinsics);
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
    (uniforms, theta_clip)
}
