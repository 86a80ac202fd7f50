//! Frame read-back: the colour and ray-depth targets copied into one mappable buffer (rows
//! padded to wgpu's copy alignment), mapped, and decoded to RGB8 and metres.

use std::sync::{Arc, Mutex};

use super::error::RenderError;

fn align_up(v: u32, a: u32) -> u32 {
    v.div_ceil(a) * a
}

/// The read-back buffer: the colour plane, then the ray-depth plane at `depth_offset`.
pub(super) struct Readback {
    buffer: wgpu::Buffer,
    /// Bytes per padded row of either plane.
    row_bytes: u32,
    /// Byte offset of the ray-depth plane.
    depth_offset: u64,
}

impl Readback {
    /// The buffer for `width` x `height` frames.
    pub(super) fn new(device: &wgpu::Device, width: u32, height: u32) -> Readback {
        let row = align_up(width * 4, wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let plane = row as u64 * height as u64;
        let depth_offset = plane.div_ceil(256) * 256;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("camera readback"),
            size: depth_offset + plane,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Readback {
            buffer,
            row_bytes: row,
            depth_offset,
        }
    }

    /// Records the copies of the `color` and ray-`depth` targets (`w` x `h`) into the buffer.
    pub(super) fn copy(
        &self,
        enc: &mut wgpu::CommandEncoder,
        color: &wgpu::Texture,
        depth: &wgpu::Texture,
        w: u32,
        h: u32,
    ) {
        let size = wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: 1,
        };
        for (tex, offset) in [(color, 0u64), (depth, self.depth_offset)] {
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: tex,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.buffer,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset,
                        bytes_per_row: Some(self.row_bytes),
                        rows_per_image: Some(h),
                    },
                },
                size,
            );
        }
    }

    /// Maps the buffer once the submitted copies are done and decodes it: colour as RGB8 and
    /// ray depth in metres (NaN = no surface), row-major, top row first. `dev_err` names the
    /// adapter in an error.
    pub(super) fn read(
        &self,
        device: &wgpu::Device,
        w: u32,
        h: u32,
        dev_err: impl Fn(String) -> RenderError,
    ) -> Result<(Vec<u8>, Vec<f32>), RenderError> {
        let slot: Arc<Mutex<Option<Result<(), wgpu::BufferAsyncError>>>> =
            Arc::new(Mutex::new(None));
        {
            let slot = slot.clone();
            self.buffer.map_async(wgpu::MapMode::Read, .., move |r| {
                if let Ok(mut s) = slot.lock() {
                    *s = Some(r);
                }
            });
        }
        device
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
                .buffer
                .get_mapped_range(..)
                .map_err(|e| dev_err(format!("read-back view: {e}")))?;
            let row = self.row_bytes as usize;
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
        self.buffer.unmap();
        Ok((rgb, depth_m))
    }
}
