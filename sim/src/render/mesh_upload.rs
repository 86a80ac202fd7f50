//! The phantom's mesh on the GPU: vertices with their normals, the index buffer (the mesh's
//! triangles, then the coarse levels of [`super::lod`]), and the chunks the culling draws.

use wgpu::util::DeviceExt;

use super::chunk::Chunk;
use super::error::RenderError;
use super::{cull, lod};
use crate::phantom::Phantom;

/// A vertex as the geometry pass reads it: position and area-weighted normal (world frame).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct Vertex {
    pos: [f32; 3],
    nrm: [f32; 3],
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

/// Refuses a mesh the renderer cannot draw: empty, non-finite or indexing past its vertices.
pub(super) fn check_mesh(phantom: &Phantom) -> Result<(), RenderError> {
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

/// The vertices of the geometry pass: `vertices` with their normals over `triangles`.
pub(super) fn gpu_vertices(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> Vec<Vertex> {
    with_normals(vertices, &vertex_normals(vertices, triangles))
}

fn with_normals(vertices: &[[f64; 3]], normals: &[[f32; 3]]) -> Vec<Vertex> {
    vertices
        .iter()
        .zip(normals)
        .map(|(p, n)| Vertex {
            pos: [p[0] as f32, p[1] as f32, p[2] as f32],
            nrm: *n,
        })
        .collect()
}

/// The chunks for culling, with coarser levels when the mesh is a ring sweep (see
/// [`super::lod`]), and the coarse triangles, which follow the mesh's own in the index buffer.
fn chunks_and_coarse(phantom: &Phantom, normals: &[[f32; 3]]) -> (Vec<Chunk>, Vec<[u32; 3]>) {
    let mesh = &phantom.mesh;
    match lod::detect(&mesh.triangles, mesh.vertices.len()) {
        Some(layout) => {
            let (mut chunks, coarse) =
                lod::ring_chunks(&mesh.vertices, normals, &layout, mesh.triangles.len());
            let tail = layout.sweep_triangles();
            for mut c in cull::chunks(
                &mesh.vertices,
                &mesh.triangles[tail..],
                cull::CHUNK_TRIANGLES,
            ) {
                c.triangles = c.triangles.start + tail as u32..c.triangles.end + tail as u32;
                chunks.push(c);
            }
            (chunks, coarse)
        }
        None => (
            cull::chunks(&mesh.vertices, &mesh.triangles, cull::CHUNK_TRIANGLES),
            Vec::new(),
        ),
    }
}

/// The phantom's mesh uploaded: vertex and index buffers and the chunks over them.
pub(super) struct MeshBuffers {
    pub(super) vertex_buf: wgpu::Buffer,
    pub(super) index_buf: wgpu::Buffer,
    pub(super) chunks: Vec<Chunk>,
}

/// Uploads `phantom`'s mesh (checked by [`check_mesh`]) to `device`.
pub(super) fn upload(device: &wgpu::Device, phantom: &Phantom) -> MeshBuffers {
    let normals = vertex_normals(&phantom.mesh.vertices, &phantom.mesh.triangles);
    let verts = with_normals(&phantom.mesh.vertices, &normals);
    let (chunks, coarse) = chunks_and_coarse(phantom, &normals);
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
    MeshBuffers {
        vertex_buf,
        index_buf,
        chunks,
    }
}
