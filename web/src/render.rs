//! The wgpu renderer: WebGPU where the browser has it, WebGL2 otherwise. One vertex buffer of
//! world-space triangles per frame (the scenes are a few thousand triangles), drawn twice:
//! opaque first, then goal and ghosts blended without depth writes.

use wasm_bindgen::prelude::*;
use web_sys::HtmlCanvasElement;

use crate::playground::Playground;
use crate::view::VERTEX_FLOATS;

const SHADER: &str = r#"
struct Uniforms { view_proj: mat4x4<f32>, eye: vec4<f32>, light: vec4<f32> };
@group(0) @binding(0) var<uniform> u: Uniforms;

struct VOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) colour: vec4<f32>,
};

@vertex
fn vs(@location(0) p: vec3<f32>, @location(1) c: vec4<f32>) -> VOut {
    var o: VOut;
    o.clip = u.view_proj * vec4<f32>(p, 1.0);
    o.world = p;
    o.colour = c;
    return o;
}

@fragment
fn fs(i: VOut) -> @location(0) vec4<f32> {
    // Flat normals from screen-space derivatives, turned towards the eye.
    var n = normalize(cross(dpdx(i.world), dpdy(i.world)));
    let to_eye = normalize(u.eye.xyz - i.world);
    if (dot(n, to_eye) < 0.0) { n = -n; }
    let l = normalize(u.light.xyz);
    let diffuse = max(dot(n, l), 0.0);
    let sky = 0.5 + 0.5 * n.z;
    // A cheap highlight (software WebGL pays for every pow per pixel).
    let h = max(dot(normalize(l + to_eye), n), 0.0);
    let h2 = h * h;
    let h4 = h2 * h2;
    let spec = h4 * h4 * 0.2;
    // Depth cue: farther surfaces fade slightly towards the background.
    let fade = clamp((distance(u.eye.xyz, i.world) - 0.6) / 3.0, 0.0, 0.45);
    let lit = i.colour.rgb * (0.25 + 0.25 * sky + 0.6 * diffuse) + vec3<f32>(spec);
    let bg = vec3<f32>(0.09, 0.10, 0.13);
    var c = mix(lit, bg, fade);
    // Colours are authored as display values: an sRGB target (light.w = 1) gets them linear.
    if (u.light.w > 0.5) { c = pow(c, vec3<f32>(2.2)); }
    return vec4<f32>(c, i.colour.a);
}
"#;

#[wasm_bindgen]
pub struct Renderer {
    surface: wgpu::Surface<'static>,
    device: wgpu::Device,
    queue: wgpu::Queue,
    config: wgpu::SurfaceConfiguration,
    opaque: wgpu::RenderPipeline,
    blended: wgpu::RenderPipeline,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    vertices: wgpu::Buffer,
    depth: wgpu::TextureView,
    backend: String,
    scratch: Vec<f32>,
}

fn depth_view(device: &wgpu::Device, w: u32, h: u32) -> wgpu::TextureView {
    device
        .create_texture(&wgpu::TextureDescriptor {
            label: Some("depth"),
            size: wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        })
        .create_view(&wgpu::TextureViewDescriptor::default())
}

fn vertex_buffer(device: &wgpu::Device, floats: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("triangles"),
        size: (floats * 4) as u64,
        usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

fn err(e: impl std::fmt::Display) -> JsValue {
    JsValue::from_str(&e.to_string())
}

/// Opens the renderer on `canvas` (its width and height attributes set the resolution).
#[wasm_bindgen]
pub async fn create_renderer(canvas: HtmlCanvasElement) -> Result<Renderer, JsValue> {
    let (w, h) = (canvas.width().max(1), canvas.height().max(1));
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::BROWSER_WEBGPU | wgpu::Backends::GL;
    let instance = wgpu::util::new_instance_with_webgpu_detection(desc).await;
    let surface = instance.create_surface(wgpu::SurfaceTarget::Canvas(canvas)).map_err(err)?;
    let adapter = instance
        .request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: Some(&surface),
            ..Default::default()
        })
        .await
        .map_err(|e| err(format!("no graphics adapter: {e}")))?;
    let backend = match adapter.get_info().backend {
        wgpu::Backend::BrowserWebGpu => "WebGPU".to_string(),
        wgpu::Backend::Gl => "WebGL2".to_string(),
        other => format!("{other:?}"),
    };
    let (device, queue) = adapter
        .request_device(&wgpu::DeviceDescriptor {
            label: Some("acssil"),
            required_limits: wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
            ..Default::default()
        })
        .await
        .map_err(err)?;
    let mut config =
        surface.get_default_config(&adapter, w, h).ok_or_else(|| err("the canvas cannot be rendered to"))?;
    // A plain (non-sRGB) target where offered: the colours are display values already, and
    // the shader then skips a per-pixel pow.
    let plain = config.format.remove_srgb_suffix();
    if surface.get_capabilities(&adapter).formats.contains(&plain) {
        config.format = plain;
    }
    surface.configure(&device, &config);

    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("scene"),
        source: wgpu::ShaderSource::Wgsl(SHADER.into()),
    });
    let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("uniforms"),
        size: 96,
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
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("scene"),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x4];
    let pipeline = |blend: bool| {
        device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some(if blend { "blended" } else { "opaque" }),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: (VERTEX_FLOATS * 4) as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &attributes,
                })],
            },
            primitive: wgpu::PrimitiveState { cull_mode: None, ..Default::default() },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(!blend),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: config.format,
                    blend: Some(if blend { wgpu::BlendState::ALPHA_BLENDING } else { wgpu::BlendState::REPLACE }),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        })
    };
    let (opaque, blended) = (pipeline(false), pipeline(true));
    Ok(Renderer {
        depth: depth_view(&device, w, h),
        vertices: vertex_buffer(&device, 1 << 18),
        surface,
        device,
        queue,
        config,
        opaque,
        blended,
        uniforms,
        bind_group,
        backend,
        scratch: vec![],
    })
}

#[wasm_bindgen]
impl Renderer {
    /// "WebGPU" or "WebGL2".
    pub fn backend(&self) -> String {
        self.backend.clone()
    }

    pub fn resize(&mut self, w: u32, h: u32) {
        let (w, h) = (w.max(1), h.max(1));
        if (w, h) == (self.config.width, self.config.height) {
            return;
        }
        self.config.width = w;
        self.config.height = h;
        self.surface.configure(&self.device, &self.config);
        self.depth = depth_view(&self.device, w, h);
    }

    /// Draws the playground's scene; `ghosts` adds the K nearest demo states. Returns the
    /// number of triangles drawn.
    pub fn draw(&mut self, pg: &mut Playground, ghosts: bool) -> Result<usize, JsValue> {
        let mut tris = std::mem::take(&mut self.scratch);
        let opaque = pg.triangles(ghosts, &mut tris);
        if (tris.len() * 4) as u64 > self.vertices.size() {
            self.vertices = vertex_buffer(&self.device, tris.len().next_power_of_two());
        }
        let aspect = self.config.width as f32 / self.config.height as f32;
        let mut u = [0.0f32; 24];
        u[..16].copy_from_slice(&pg.camera.view_projection(aspect).to_cols_array());
        u[16..19].copy_from_slice(&pg.camera.eye().to_array());
        let srgb = self.config.format.is_srgb();
        u[20..24].copy_from_slice(&[0.4, -0.6, 1.0, if srgb { 1.0 } else { 0.0 }]);
        self.queue.write_buffer(&self.uniforms, 0, &bytes(&u));
        self.queue.write_buffer(&self.vertices, 0, &bytes(&tris));
        let frame = match self.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(f) | wgpu::CurrentSurfaceTexture::Suboptimal(f) => f,
            _ => {
                self.surface.configure(&self.device, &self.config);
                self.scratch = tris;
                return Ok(0);
            }
        };
        let view = frame.texture.create_view(&wgpu::TextureViewDescriptor::default());
        let mut encoder = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("frame") });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("scene"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations { load: wgpu::LoadOp::Clear(background(srgb)), store: wgpu::StoreOp::Store },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.depth,
                    depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Store }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            let per_vertex = VERTEX_FLOATS;
            let (opaque_v, total_v) = ((opaque / per_vertex) as u32, (tris.len() / per_vertex) as u32);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.set_pipeline(&self.opaque);
            pass.draw(0..opaque_v, 0..1);
            if total_v > opaque_v {
                pass.set_pipeline(&self.blended);
                pass.draw(opaque_v..total_v, 0..1);
            }
        }
        self.queue.submit([encoder.finish()]);
        self.queue.present(frame);
        // Reclaim finished submissions (write_buffer's staging memory) every frame; on WebGL
        // nothing else polls the device.
        let _ = self.device.poll(wgpu::PollType::Poll);
        let n = tris.len() / (3 * VERTEX_FLOATS);
        self.scratch = tris;
        Ok(n)
    }
}

/// The page's background colour, linearised for an sRGB target.
fn background(srgb: bool) -> wgpu::Color {
    let c = |v: f64| if srgb { v.powf(2.2) } else { v };
    wgpu::Color { r: c(0.09), g: c(0.10), b: c(0.13), a: 1.0 }
}

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
