//! The GPU side of a renderer: the geometry and shading pipelines of `scene.wgsl`, their bind
//! groups, the render targets and the read-back buffer (see "Deferred shading" in the
//! [`super`] module doc).

use wgpu::util::DeviceExt;

use super::mesh_upload::Vertex;
use super::readback::Readback;
use super::uniforms::Uniforms;

/// The shading pass's colour target.
pub(super) const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
/// Ray depth as the bits of an f32 in an R32Uint target (R32Float is not renderable on GLES).
pub(super) const DEPTH_OUT_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Uint;
/// The geometry pass's z-buffer.
pub(super) const ZBUF_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// The geometry pass's shading normal (camera frame; bits of the f32 components, w unused:
/// integer because the GL backend cannot render to 32-bit float targets).
pub(super) const NORMAL_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Uint;

/// A renderer's wgpu objects.
pub(super) struct Gpu {
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    /// The geometry pass: ray depth and shading normal per pixel.
    pub(super) pipeline: wgpu::RenderPipeline,
    /// The shading pass: one full-image triangle that lights each pixel once.
    pub(super) shade_pipeline: wgpu::RenderPipeline,
    pub(super) bind_group: wgpu::BindGroup,
    /// The geometry pass's outputs as the shading pass's inputs.
    pub(super) gbuffer_bind_group: wgpu::BindGroup,
    pub(super) uniform_buf: wgpu::Buffer,
    pub(super) vertex_buf: wgpu::Buffer,
    pub(super) index_buf: wgpu::Buffer,
    pub(super) color_tex: wgpu::Texture,
    pub(super) depth_tex: wgpu::Texture,
    pub(super) color_view: wgpu::TextureView,
    pub(super) depth_view: wgpu::TextureView,
    pub(super) zbuf_view: wgpu::TextureView,
    pub(super) normal_view: wgpu::TextureView,
    /// The buffer colour and ray depth are copied to and read from.
    pub(super) readback: Readback,
}

impl Gpu {
    /// The pipelines, bind groups and targets of a `width` x `height` camera drawing the mesh in
    /// `vertex_buf` and `index_buf`,
    /// with `uniforms` as the first uniform values.
    pub(super) fn new(
        device: wgpu::Device,
        queue: wgpu::Queue,
        uniforms: &Uniforms,
        vertex_buf: wgpu::Buffer,
        index_buf: wgpu::Buffer,
        width: u32,
        height: u32,
    ) -> Gpu {
        let uniform_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("camera uniforms"),
            contents: bytemuck::bytes_of(uniforms),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("scene.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("scene.wgsl").into()),
        });
        let bgl = uniform_layout(&device);
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("camera bg"),
            layout: &bgl,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: uniform_buf.as_entire_binding(),
            }],
        });
        let gbl = gbuffer_layout(&device);
        let pipeline = geometry_pipeline(&device, &shader, &bgl);
        let shade_pipeline = shading_pipeline(&device, &shader, &bgl, &gbl);
        let targets = Targets::new(&device, width, height);
        let gbuffer_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("camera gbuffer bg"),
            layout: &gbl,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&targets.depth_view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&targets.normal_view),
                },
            ],
        });
        let readback = Readback::new(&device, width, height);
        Gpu {
            color_view: targets.color_tex.create_view(&Default::default()),
            depth_view: targets.depth_view,
            normal_view: targets.normal_view,
            zbuf_view: targets.zbuf.create_view(&Default::default()),
            device,
            queue,
            pipeline,
            shade_pipeline,
            bind_group,
            gbuffer_bind_group,
            uniform_buf,
            vertex_buf,
            index_buf,
            color_tex: targets.color_tex,
            depth_tex: targets.depth_tex,
            readback,
        }
    }
}

/// Group 0: the uniform block, read by both passes.
fn uniform_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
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
    })
}

/// Group 1 of the shading pass: the geometry pass's ray depth and normal.
fn gbuffer_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    let texture = |binding| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Uint,
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    };
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("camera gbuffer bgl"),
        entries: &[texture(0), texture(1)],
    })
}

/// The geometry pass: ray depth and shading normal per pixel, back faces culled.
fn geometry_pipeline(
    device: &wgpu::Device,
    shader: &wgpu::ShaderModule,
    bgl: &wgpu::BindGroupLayout,
) -> wgpu::RenderPipeline {
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("camera geometry layout"),
        bind_group_layouts: &[Some(bgl)],
        immediate_size: 0,
    });
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("camera geometry pipeline"),
        layout: Some(&layout),
        vertex: wgpu::VertexState {
            module: shader,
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
            module: shader,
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
    })
}

/// The shading pass: one full-image triangle that lights each pixel once.
fn shading_pipeline(
    device: &wgpu::Device,
    shader: &wgpu::ShaderModule,
    bgl: &wgpu::BindGroupLayout,
    gbl: &wgpu::BindGroupLayout,
) -> wgpu::RenderPipeline {
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("camera shading layout"),
        bind_group_layouts: &[Some(bgl), Some(gbl)],
        immediate_size: 0,
    });
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("camera shading pipeline"),
        layout: Some(&layout),
        vertex: wgpu::VertexState {
            module: shader,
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
            module: shader,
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
    })
}

/// The render targets: colour, ray depth and normal (the latter two read by the shading pass),
/// and the z-buffer.
struct Targets {
    color_tex: wgpu::Texture,
    depth_tex: wgpu::Texture,
    depth_view: wgpu::TextureView,
    normal_view: wgpu::TextureView,
    zbuf: wgpu::Texture,
}

impl Targets {
    fn new(device: &wgpu::Device, width: u32, height: u32) -> Targets {
        let size = wgpu::Extent3d {
            width,
            height,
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
        let zbuf = tex(
            "camera z-buffer",
            ZBUF_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        Targets {
            color_tex,
            depth_tex,
            depth_view,
            normal_view,
            zbuf,
        }
    }
}
