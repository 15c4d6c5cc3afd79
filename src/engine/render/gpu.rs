//! The wgpu offscreen renderer: one pass into an sRGB colour target and an
//! R32Uint metric-depth target, read back through row-padded buffers. The
//! vertex buffer is refilled every frame (fragments change after cuts).

use super::{CameraModel, Frame, Lighting, RenderError, RenderScene, Renderer, WgpuError};
use bytemuck::{Pod, Zeroable};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Vertex {
    position: [f32; 3],
    normal: [f32; 3],
    albedo: [f32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Uniforms {
    view_proj: [[f32; 4]; 4],
    eye: [f32; 4],
    forward: [f32; 4],
    towards_light: [f32; 4],
    weights: [f32; 4],
}

const COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Uint;
const ZBUFFER_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// Size-dependent targets and readback buffers.
struct Targets {
    height: u32,
    width: u32,
    colour: wgpu::Texture,
    depth: wgpu::Texture,
    zbuffer: wgpu::Texture,
    colour_readback: wgpu::Buffer,
    depth_readback: wgpu::Buffer,
    padded_row: u32,
}

/// The wgpu renderer (Vulkan or GL backend).
pub struct GpuRenderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::RenderPipeline,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    vertices: Option<(wgpu::Buffer, u64)>,
    targets: Option<Targets>,
    lighting: Lighting,
    adapter: wgpu::AdapterInfo,
}

/// The first adapter on the Vulkan or GL backend (narrowed by
/// `WGPU_BACKEND`), its device and queue.
fn open_device() -> Result<(wgpu::Device, wgpu::Queue, wgpu::AdapterInfo), RenderError> {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = (wgpu::Backends::VULKAN | wgpu::Backends::GL).with_env();
    let instance = wgpu::Instance::new(desc);
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        force_fallback_adapter: false,
        compatible_surface: None,
        ..Default::default()
    }))
    .map_err(RenderError::NoAdapter)?;
    let info = adapter.get_info();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("mandoline"),
        required_features: wgpu::Features::empty(),
        required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
        ..Default::default()
    }))
    .map_err(|cause| RenderError::Device { adapter: info.name.clone(), cause })?;
    Ok((device, queue, info))
}

/// The pipeline that draws the triangles' colour and depth, with the
/// uniforms of `layout` and the shader.
fn render_pipeline(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    shader: &wgpu::ShaderModule,
) -> wgpu::RenderPipeline {
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("mandoline"),
        bind_group_layouts: &[Some(layout)],
        immediate_size: 0,
    });
    let attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3];
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("mandoline"),
        layout: Some(&pipeline_layout),
        vertex: wgpu::VertexState {
            module: shader,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Vertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &attributes,
            })],
        },
        primitive: wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            front_face: wgpu::FrontFace::Ccw,
            cull_mode: Some(wgpu::Face::Back),
            ..Default::default()
        },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: ZBUFFER_FORMAT,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: Default::default(),
            bias: Default::default(),
        }),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState {
            module: shader,
            entry_point: Some("fs_main"),
            compilation_options: Default::default(),
            targets: &[
                Some(wgpu::ColorTargetState {
                    format: COLOUR_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                }),
                Some(wgpu::ColorTargetState {
                    format: DEPTH_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                }),
            ],
        }),
        multiview_mask: None,
        cache: None,
    })
}

impl GpuRenderer {
    /// Opens the first adapter on the Vulkan or GL backend (no surface, no
    /// display server needed); `WGPU_BACKEND` (e.g. `vulkan`, `gl`)
    /// narrows the choice.
    pub fn new(lighting: Lighting) -> Result<Self, RenderError> {
        let (device, queue, info) = open_device()?;
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("mandoline shader"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shader.wgsl").into()),
        });
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("uniforms"),
            size: std::mem::size_of::<Uniforms>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("uniforms"),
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
            label: Some("uniforms"),
            layout: &layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: uniforms.as_entire_binding() }],
        });
        let pipeline = render_pipeline(&device, &layout, &shader);
        Ok(Self {
            device,
            queue,
            pipeline,
            uniforms,
            bind_group,
            vertices: None,
            targets: None,
            lighting,
            adapter: info,
        })
    }

    fn targets(&mut self, height: u32, width: u32) -> &Targets {
        let fits = self.targets.as_ref().is_some_and(|t| t.height == height && t.width == width);
        if !fits {
            let size = wgpu::Extent3d { width, height, depth_or_array_layers: 1 };
            let texture = |format, usage, label| {
                self.device.create_texture(&wgpu::TextureDescriptor {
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
            let out = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
            let padded_row =
                (4 * width).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
            let readback = |label| {
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size: (padded_row * height) as u64,
                    usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                    mapped_at_creation: false,
                })
            };
            self.targets = Some(Targets {
                height,
                width,
                colour: texture(COLOUR_FORMAT, out, "colour"),
                depth: texture(DEPTH_FORMAT, out, "metric depth"),
                zbuffer: texture(ZBUFFER_FORMAT, wgpu::TextureUsages::RENDER_ATTACHMENT, "z-buffer"),
                colour_readback: readback("colour readback"),
                depth_readback: readback("depth readback"),
                padded_row,
            });
        }
        self.targets.as_ref().expect("targets were just created")
    }
}

impl GpuRenderer {
    /// Refuses a frame size this adapter cannot draw.
    fn check_resolution(&self, h: u32, w: u32) -> Result<(), RenderError> {
        let max = self.device.limits().max_texture_dimension_2d;
        if h == 0 || w == 0 || h > max || w > max {
            return Err(RenderError::Resolution {
                height: h,
                width: w,
                why: format!("each side must be in 1..={max} on this adapter"),
            });
        }
        Ok(())
    }

    /// Writes the frame's uniforms and vertices (growing the vertex buffer
    /// when needed); returns the number of vertices.
    fn upload(&mut self, camera: &CameraModel, scene: &RenderScene) -> u32 {
        // Vertices, refilled every frame, drawn in reverse: the scene lists
        // the kitchen first (floor, table, board) and the pieces last, and
        // drawn nearest first the depth test discards most of the kitchen's
        // covered fragments before they are shaded (lavapipe: 0.45 ms less
        // CPU a 128x256 data-set sample of two frames).
        let vertices: Vec<Vertex> = scene
            .triangles
            .iter()
            .zip(&scene.normals)
            .zip(&scene.albedo)
            .rev()
            .flat_map(|((tri, n), c)| {
                tri.map(|p| Vertex { position: p.to_array(), normal: n.to_array(), albedo: *c })
            })
            .collect();
        let bytes: &[u8] = bytemuck::cast_slice(&vertices);
        let needed = (bytes.len() as u64).max(64);
        if self.vertices.as_ref().is_none_or(|(_, cap)| *cap < needed) {
            let cap = needed.next_power_of_two();
            let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("vertices"),
                size: cap,
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.vertices = Some((buf, cap));
        }
        let l = self.lighting;
        let uniforms = Uniforms {
            view_proj: camera.view_projection().to_cols_array_2d(),
            eye: camera.eye.extend(1.0).to_array(),
            forward: camera.forward.extend(0.0).to_array(),
            towards_light: l.towards_light.extend(0.0).to_array(),
            weights: [l.ambient, l.diffuse, 0.0, 0.0],
        };
        self.queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&uniforms));
        if let Some((buf, _)) = &self.vertices {
            self.queue.write_buffer(buf, 0, bytes);
        }
        vertices.len() as u32
    }

    /// The frame's commands: one pass drawing `vertex_count` vertices into
    /// the colour and metric-depth targets, then both copied to their
    /// readback buffers.
    fn encode_frame(&self, t: &Targets, vertex_count: u32) -> wgpu::CommandEncoder {
        let (h, w) = (t.height, t.width);
        let (colour_view, depth_view, z_view) = (
            t.colour.create_view(&Default::default()),
            t.depth.create_view(&Default::default()),
            t.zbuffer.create_view(&Default::default()),
        );
        let mut encoder =
            self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("frame") });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("frame"),
                color_attachments: &[
                    Some(wgpu::RenderPassColorAttachment {
                        view: &colour_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                    Some(wgpu::RenderPassColorAttachment {
                        view: &depth_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                ],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &z_view,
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
            if let Some((buf, _)) = &self.vertices
                && vertex_count > 0
            {
                let used = u64::from(vertex_count) * std::mem::size_of::<Vertex>() as u64;
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &self.bind_group, &[]);
                pass.set_vertex_buffer(0, buf.slice(..used));
                pass.draw(0..vertex_count, 0..1);
            }
        }
        for (texture, buffer) in [(&t.colour, &t.colour_readback), (&t.depth, &t.depth_readback)] {
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(t.padded_row),
                        rows_per_image: Some(h),
                    },
                },
                wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
            );
        }
        encoder
    }

    /// Waits for the submitted frame and copies its readback buffers into
    /// a [`Frame`] (padded rows cut, alpha dropped).
    fn read_back(&self, t: &Targets) -> Result<Frame, RenderError> {
        let (h, w) = (t.height, t.width);
        let (tx, rx) = std::sync::mpsc::channel();
        for buffer in [&t.colour_readback, &t.depth_readback] {
            let tx = tx.clone();
            buffer.slice(..).map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
        }
        let failed = RenderError::Wgpu;
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| failed(WgpuError::Poll(e)))?;
        for _ in 0..2 {
            rx.recv()
                .map_err(|e| failed(WgpuError::Unanswered(e)))?
                .map_err(|e| failed(WgpuError::Readback(e)))?;
        }
        let n = (h * w) as usize;
        let mut frame =
            Frame { height: h, width: w, rgb: Vec::with_capacity(3 * n), depth: Vec::with_capacity(n) };
        {
            let colour =
                t.colour_readback.slice(..).get_mapped_range().map_err(|e| failed(WgpuError::Range(e)))?;
            let depth =
                t.depth_readback.slice(..).get_mapped_range().map_err(|e| failed(WgpuError::Range(e)))?;
            let (row_bytes, padded) = (4 * w as usize, t.padded_row as usize);
            let colour_rows = colour.chunks(padded).take(h as usize).map(|r| &r[..row_bytes]);
            let depth_rows = depth.chunks(padded).take(h as usize).map(|r| &r[..row_bytes]);
            for (c, d) in colour_rows.zip(depth_rows) {
                for px in c.chunks_exact(4) {
                    frame.rgb.extend_from_slice(&px[..3]);
                }
                for px in d.chunks_exact(4) {
                    frame.depth.push(f32::from_le_bytes([px[0], px[1], px[2], px[3]]));
                }
            }
        }
        t.colour_readback.unmap();
        t.depth_readback.unmap();
        if frame.rgb.len() != 3 * n || frame.depth.len() != n {
            return Err(RenderError::Gpu(format!(
                "readback gave {} colour and {} depth values for a {h}x{w} frame",
                frame.rgb.len() / 3,
                frame.depth.len()
            )));
        }
        Ok(frame)
    }
}

impl Renderer for GpuRenderer {
    fn render(&mut self, camera: &CameraModel, scene: &RenderScene) -> Result<Frame, RenderError> {
        let (h, w) = (camera.height, camera.width);
        self.check_resolution(h, w)?;
        let vertex_count = self.upload(camera, scene);
        self.targets(h, w);
        let t = self
            .targets
            .as_ref()
            .ok_or_else(|| RenderError::Gpu("the render targets were not made".into()))?;
        let encoder = self.encode_frame(t, vertex_count);
        let _wait = crate::phase!("render wait and readback");
        self.queue.submit([encoder.finish()]);
        self.read_back(t)
    }

    fn describe(&self) -> String {
        format!("wgpu {:?} on {} ({:?})", self.adapter.backend, self.adapter.name, self.adapter.device_type)
    }
}
