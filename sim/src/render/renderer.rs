//! The headless camera renderer for one phantom: built from the adapter, the mesh, the uniforms
//! and the pipelines of the sibling modules, it draws a frame (geometry pass, shading pass) and
//! reads colour and ray depth back, with the distance culling's redraw (see the [`super`]
//! module doc).

use std::mem::ManuallyDrop;

use endotwin_hal::{CameraFrame, CameraIntrinsics, Stamp};
use nalgebra::Isometry3;

use super::adapter::{self, AdapterChoice, AdapterDescription};
use super::distance_cull::{self, FAR_M};
use super::driver_lock::gpu_access;
use super::error::RenderError;
use super::pipeline::Gpu;
use super::uniforms::{self, cols_f32, Uniforms};
use super::{cull, lens, lighting, lod, mesh_upload};
use crate::config::{CameraConfig, LightConfig};
use crate::phantom::Phantom;
use crate::rng::SimRng;

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    /// The RGB8 image the controller sees (with the renderer's intrinsics).
    pub frame: CameraFrame,
    /// Ground truth (sim-only): **ray distance** from the camera centre to the surface along
    /// each pixel's ray, in metres, row-major, top row first; NaN where no surface.
    pub depth_m: Vec<f32>,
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

/// The headless camera renderer for one phantom.
pub struct Renderer {
    /// Every wgpu object, dropped under
    /// [`GPU_ACCESS`](super::driver_lock::GPU_ACCESS) (see there).
    gpu: ManuallyDrop<Gpu>,
    /// Triangles of the phantom's mesh (the index buffer holds the coarse levels after them).
    mesh_triangles: usize,
    /// Triangles drawn for the last frame.
    last_drawn: usize,
    /// The distance culling of the next frame, m (see [`distance_cull`]).
    far_cull_m: f64,
    /// Frames drawn twice.
    redraws: u64,
    chunks: Vec<cull::Chunk>,
    /// The level-of-detail rule (`None`: the exact mesh everywhere).
    lod: Option<lod::LodRule>,
    theta_clip: f64,
    intrinsics: CameraIntrinsics,
    /// The camera's round field of view ([`lens::apply_fov_mask`]), if any.
    fov_mask_radius_frac: Option<f64>,
    uniforms: Uniforms,
    adapter: AdapterDescription,
    errors: adapter::ErrorLog,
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

    /// [`Renderer::with_adapter`]'s work, under [`GPU_ACCESS`](super::driver_lock::GPU_ACCESS).
    fn build(
        phantom: &Phantom,
        camera: &CameraConfig,
        lights: &LightConfig,
        choice: AdapterChoice,
    ) -> Result<Renderer, RenderError> {
        let intrinsics = lens::intrinsics_from_config(camera)?;
        let tip = lighting::tip_lights(lights)?;
        mesh_upload::check_mesh(phantom)?;
        let (adapter, adapter_desc) = adapter::pick(choice)?;
        let (device, queue, errors) = adapter::open_device(&adapter, &adapter_desc, camera)?;
        let mesh = mesh_upload::upload(&device, phantom);
        let (uniforms, theta_clip) =
            uniforms::initial(&intrinsics, &tip, lights, camera, phantom.material);
        let gpu = Gpu::new(
            device,
            queue,
            &uniforms,
            mesh.vertex_buf,
            mesh.index_buf,
            camera.width,
            camera.height,
        );
        Ok(Renderer {
            gpu: ManuallyDrop::new(gpu),
            mesh_triangles: phantom.mesh.triangles.len(),
            last_drawn: 0,
            far_cull_m: FAR_M,
            redraws: 0,
            lod: lod_rule(&mesh.chunks, &intrinsics, camera.level_of_detail),
            chunks: mesh.chunks,
            theta_clip,
            intrinsics,
            fov_mask_radius_frac: camera.fov_mask_radius_frac,
            uniforms,
            adapter: adapter_desc,
            errors,
        })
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
        let verts = mesh_upload::gpu_vertices(vertices, triangles);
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
        let mut deepest = distance_cull::deepest_m(&depth_m);
        if distance_cull::must_redraw(far, deepest) {
            (rgb, depth_m) = self.draw_and_read(world_from_camera, FAR_M)?;
            deepest = distance_cull::deepest_m(&depth_m);
            self.redraws += 1;
        }
        self.far_cull_m = distance_cull::next_far_m(deepest);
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

    /// Whether distant chunks are drawn coarser now ([`Renderer::set_level_of_detail`], on a
    /// ring-sweep phantom).
    pub(super) fn level_of_detail(&self) -> bool {
        self.lod.is_some()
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
        self.gpu
            .readback
            .copy(&mut enc, &self.gpu.color_tex, &self.gpu.depth_tex, w, h);
        self.gpu.queue.submit([enc.finish()]);
        let dev_err = |reason: String| RenderError::Device {
            adapter: self.adapter.to_string(),
            reason,
        };
        let (rgb, depth_m) = self.gpu.readback.read(&self.gpu.device, w, h, dev_err)?;
        self.take_errors()?;
        Ok((rgb, depth_m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_mesh_is_reported_not_panicked() {
        let mut p = super::super::testmesh::straight_closed_tube(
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
