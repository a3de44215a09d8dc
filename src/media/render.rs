//! The remote site's renderer: the twin drawn with wgpu, offscreen, over a background frame
//! (thesis 3.1: "the graphic arm is embedded into the video frames").
//!
//! Everything the scene has is drawn from the scene's camera: the arm's URDF visual geometry
//! (boxes, cylinders, spheres, capsules, and meshes as their convex hulls, the same shapes the
//! physics collides) at the link poses the twin reports, with the URDF's colours; the table, the
//! pick object and the place target. A depth buffer orders them and each surface is lit by the
//! scene's directional lights plus an ambient term (Lambert). The background is drawn first as a
//! full-screen texture, stretched to the output size, so the arm appears over the camera's view.
//! The frame is read back as RGBA.
//!
//! It runs on whatever wgpu finds: a GPU where there is one, and otherwise Mesa's software Vulkan
//! (lavapipe) or GL (llvmpipe), which the setup script installs. `WGPU_BACKEND=gl` or `vulkan`
//! chooses.

use nalgebra::{Isometry3, Matrix3, Matrix4, Perspective3, Point3, Vector3};

use super::Image;
use crate::sim::mesh::MeshError;
use crate::sim::urdf::{Model, Shape};
use crate::sim::Scene;

/// Errors of the renderer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    /// No graphics adapter.
    #[error("no graphics adapter ({0}); install Mesa's software renderers (mesa-vulkan-drivers, libgl1-mesa-dri; scripts/setup.sh does) or set WGPU_BACKEND")]
    NoAdapter(String),
    /// The device could not be opened.
    #[error("opening the graphics device: {0}")]
    Device(String),
    /// Reading the frame back failed.
    #[error("reading the frame back: {0}")]
    Readback(String),
    /// A mesh could not be read or has no volume to draw.
    #[error("link `{link}`: {source}")]
    Mesh {
        /// The link.
        link: String,
        /// What went wrong.
        source: crate::sim::mesh::MeshError,
    },
    /// A size out of range.
    #[error("render size {0}×{1} is not within 16..=8192")]
    Size(u32, u32),
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    p: [f32; 3],
    n: [f32; 3],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Instance {
    model: [[f32; 4]; 4],
    normal: [[f32; 4]; 3],
    color: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Globals {
    view_proj: [[f32; 4]; 4],
    /// Direction the light travels (xyz) and its intensity (w).
    lights: [[f32; 4]; 4],
    /// x: number of lights, y: ambient.
    params: [f32; 4],
}

const SHADER: &str = r#"
struct Globals {
    view_proj: mat4x4<f32>,
    lights: array<vec4<f32>, 4>,
    params: vec4<f32>,
};
@group(0) @binding(0) var<uniform> g: Globals;

struct VOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) n: vec3<f32>,
    @location(1) color: vec4<f32>,
};

@vertex
fn vs_scene(
    @location(0) p: vec3<f32>, @location(1) n: vec3<f32>,
    @location(2) m0: vec4<f32>, @location(3) m1: vec4<f32>,
    @location(4) m2: vec4<f32>, @location(5) m3: vec4<f32>,
    @location(6) n0: vec4<f32>, @location(7) n1: vec4<f32>, @location(8) n2: vec4<f32>,
    @location(9) color: vec4<f32>,
) -> VOut {
    let model = mat4x4<f32>(m0, m1, m2, m3);
    let nm = mat3x3<f32>(n0.xyz, n1.xyz, n2.xyz);
    var out: VOut;
    out.pos = g.view_proj * model * vec4<f32>(p, 1.0);
    out.n = nm * n;
    out.color = color;
    return out;
}

@fragment
fn fs_scene(v: VOut) -> @location(0) vec4<f32> {
    let n = normalize(v.n);
    var light = g.params.y;
    let count = u32(g.params.x);
    for (var i = 0u; i < count; i = i + 1u) {
        let l = g.lights[i];
        light = light + l.w * max(dot(n, -normalize(l.xyz)), 0.0);
    }
    return vec4<f32>(min(v.color.rgb * light, vec3<f32>(1.0)), 1.0);
}

@group(0) @binding(0) var bg_tex: texture_2d<f32>;
@group(0) @binding(1) var bg_samp: sampler;

struct BgOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) uv: vec2<f32>,
};

@vertex
fn vs_bg(@builtin(vertex_index) i: u32) -> BgOut {
    // One triangle covering the screen.
    let x = f32((i << 1u) & 2u);
    let y = f32(i & 2u);
    var out: BgOut;
    out.pos = vec4<f32>(x * 2.0 - 1.0, 1.0 - y * 2.0, 0.0, 1.0);
    out.uv = vec2<f32>(x, y);
    return out;
}

@fragment
fn fs_bg(v: BgOut) -> @location(0) vec4<f32> {
    return textureSample(bg_tex, bg_samp, v.uv);
}
"#;

/// Which mesh an item draws: an index range of the shared buffers.
#[derive(Debug, Clone, Copy)]
struct MeshRange {
    first: u32,
    count: u32,
    base: i32,
}

/// Something drawn: a mesh, its pose in its carrier's frame with a scale, a colour.
#[derive(Debug, Clone)]
struct Item {
    /// Link index, or None for a world-fixed item, or Some(usize::MAX) for the object.
    carrier: Carrier,
    local: Isometry3<f64>,
    scale: [f64; 3],
    mesh: MeshRange,
    color: [f32; 4],
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Carrier {
    World,
    Link(usize),
    Object,
}

/// What the renderer draws the twin at: every URDF link's world pose and the object's.
#[derive(Debug, Clone, PartialEq)]
pub struct Poses {
    /// World pose of each URDF link, by link index.
    pub links: Vec<Isometry3<f64>>,
    /// World pose of the object's centre.
    pub object: Isometry3<f64>,
}

impl Poses {
    /// The twin's current poses.
    pub fn of(twin: &crate::sim::Twin, model: &Model) -> Self {
        Poses {
            links: (0..model.links.len()).map(|l| twin.link_pose(l)).collect(),
            object: twin.object_pose(),
        }
    }
}

/// The offscreen renderer (see the module docs).
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter_info: String,
    width: u32,
    height: u32,
    scene_pipeline: wgpu::RenderPipeline,
    bg_pipeline: wgpu::RenderPipeline,
    globals_group: wgpu::BindGroup,
    bg_layout: wgpu::BindGroupLayout,
    bg_sampler: wgpu::Sampler,
    bg_group: wgpu::BindGroup,
    bg_texture: wgpu::Texture,
    bg_size: (u32, u32),
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    instances: wgpu::Buffer,
    color: wgpu::Texture,
    color_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    readback: wgpu::Buffer,
    padded_row: u32,
    items: Vec<Item>,
    /// Whether the table and the target are drawn (false: the twin alone, for an overlay).
    world_visible: bool,
    view_proj: Matrix4<f64>,
    globals: wgpu::Buffer,
    globals_data: Globals,
    /// The scene, for its camera when it turns.
    scene: Scene,
    /// The camera's turn from its rest.
    turn: crate::vr::view::Turn,
    scratch: Vec<Instance>,
}

/// A unit box (side 1, centred).
fn unit_box(v: &mut Vec<Vertex>, i: &mut Vec<u32>) -> (u32, u32) {
    let first = i.len() as u32;
    let base = v.len() as u32;
    let faces: [([f32; 3], [f32; 3], [f32; 3]); 6] = [
        ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
        ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
        ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
        ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]),
    ];
    for (f, (n, a, b)) in faces.iter().enumerate() {
        for (sa, sb) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let p = [
                0.5 * (n[0] + sa * a[0] + sb * b[0]),
                0.5 * (n[1] + sa * a[1] + sb * b[1]),
                0.5 * (n[2] + sa * a[2] + sb * b[2]),
            ];
            v.push(Vertex { p, n: *n });
        }
        let o = base + 4 * f as u32;
        i.extend_from_slice(&[o, o + 1, o + 2, o, o + 2, o + 3]);
    }
    (first, i.len() as u32 - first)
}

/// A unit cylinder along z (radius 1, length 1, centred), `seg` segments.
fn unit_cylinder(v: &mut Vec<Vertex>, i: &mut Vec<u32>, seg: u32) -> (u32, u32) {
    let first = i.len() as u32;
    let base = v.len() as u32;
    for k in 0..=seg {
        let a = std::f32::consts::TAU * k as f32 / seg as f32;
        let (s, c) = a.sin_cos();
        v.push(Vertex {
            p: [c, s, -0.5],
            n: [c, s, 0.0],
        });
        v.push(Vertex {
            p: [c, s, 0.5],
            n: [c, s, 0.0],
        });
    }
    for k in 0..seg {
        let o = base + 2 * k;
        i.extend_from_slice(&[o, o + 2, o + 3, o, o + 3, o + 1]);
    }
    for (z, nz) in [(0.5f32, 1.0f32), (-0.5, -1.0)] {
        let centre = v.len() as u32;
        v.push(Vertex {
            p: [0.0, 0.0, z],
            n: [0.0, 0.0, nz],
        });
        for k in 0..=seg {
            let a = std::f32::consts::TAU * k as f32 / seg as f32;
            let (s, c) = a.sin_cos();
            v.push(Vertex {
                p: [c, s, z],
                n: [0.0, 0.0, nz],
            });
        }
        for k in 0..seg {
            let (a, b) = (centre + 1 + k, centre + 2 + k);
            if nz > 0.0 {
                i.extend_from_slice(&[centre, a, b]);
            } else {
                i.extend_from_slice(&[centre, b, a]);
            }
        }
    }
    (first, i.len() as u32 - first)
}

/// A unit sphere (radius 1), `seg` × `seg / 2` quads.
fn unit_sphere(v: &mut Vec<Vertex>, i: &mut Vec<u32>, seg: u32) -> (u32, u32) {
    let first = i.len() as u32;
    let base = v.len() as u32;
    let rings = seg / 2;
    for r in 0..=rings {
        let th = std::f32::consts::PI * r as f32 / rings as f32;
        for k in 0..=seg {
            let ph = std::f32::consts::TAU * k as f32 / seg as f32;
            let p = [th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()];
            v.push(Vertex { p, n: p });
        }
    }
    for r in 0..rings {
        for k in 0..seg {
            let a = base + r * (seg + 1) + k;
            let b = a + seg + 1;
            i.extend_from_slice(&[a, b, b + 1, a, b + 1, a + 1]);
        }
    }
    (first, i.len() as u32 - first)
}

/// The convex hull of a mesh file's vertices (flat-shaded).
fn hull(
    v: &mut Vec<Vertex>,
    i: &mut Vec<u32>,
    points: &[[f64; 3]],
    path: &std::path::Path,
) -> Result<(u32, u32), MeshError> {
    use rapier3d::glamx::Vec3;
    let pts: Vec<Vec3> = points
        .iter()
        .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
        .collect();
    let no_volume = || MeshError::NoVolume {
        path: path.to_path_buf(),
        vertices: pts.len(),
    };
    if pts.len() < 4 {
        return Err(no_volume());
    }
    let (hp, tris) = rapier3d::parry::transformation::convex_hull(&pts);
    if tris.is_empty() {
        return Err(no_volume());
    }
    let first = i.len() as u32;
    for t in tris {
        let [a, b, c] = t.map(|k| hp[k as usize]);
        let n = (b - a).cross(c - a).normalize_or_zero();
        let n = [n.x, n.y, n.z];
        let o = v.len() as u32;
        for p in [a, b, c] {
            v.push(Vertex {
                p: [p.x, p.y, p.z],
                n,
            });
        }
        i.extend_from_slice(&[o, o + 1, o + 2]);
    }
    Ok((first, i.len() as u32 - first))
}

fn to_f32_4x4(m: &Matrix4<f64>) -> [[f32; 4]; 4] {
    let mut out = [[0.0f32; 4]; 4];
    for c in 0..4 {
        for r in 0..4 {
            out[c][r] = m[(r, c)] as f32;
        }
    }
    out
}

/// The GPU: `WGPU_BACKEND`'s adapter, or Vulkan (or Metal), or GL; its device and queue, and
/// the adapter's description.
fn gpu() -> Result<(wgpu::Device, wgpu::Queue, String), RenderError> {
    // WGPU_BACKEND chooses; otherwise Vulkan (or Metal), and GL only if neither has an
    // adapter (probing GL first would print EGL's complaints on a headless machine).
    let tries = match wgpu::Backends::from_env() {
        Some(b) => vec![b],
        None => vec![
            wgpu::Backends::VULKAN | wgpu::Backends::METAL,
            wgpu::Backends::GL,
        ],
    };
    let mut found = None;
    let mut why = String::new();
    for backends in tries {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        match pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        })) {
            Ok(a) => {
                found = Some(a);
                break;
            }
            Err(e) => why = e.to_string(),
        }
    }
    let adapter = found.ok_or(RenderError::NoAdapter(why))?;
    let info = adapter.get_info();
    let adapter_info = format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type);
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("teletwin renderer"),
        required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
        ..Default::default()
    }))
    .map_err(|e| RenderError::Device(e.to_string()))?;

    Ok((device, queue, adapter_info))
}

/// The vertices and indices of the unit shapes and each mesh's hull, and what is drawn: every
/// link's visuals, the table, the target and the object.
fn scene_geometry(scene: &Scene, model: &Model) -> Result<Geometry, RenderError> {
    // Geometry: the unit shapes, then each mesh's hull.
    let (mut verts, mut idx) = (Vec::new(), Vec::new());
    let range = |(first, count): (u32, u32)| MeshRange {
        first,
        count,
        base: 0,
    };
    let cube = range(unit_box(&mut verts, &mut idx));
    let cylinder = range(unit_cylinder(&mut verts, &mut idx, 32));
    let sphere = range(unit_sphere(&mut verts, &mut idx, 24));
    let mut items = Vec::new();
    let rgba = |c: [f64; 4]| [c[0] as f32, c[1] as f32, c[2] as f32, c[3] as f32];
    for (li, link) in model.links.iter().enumerate() {
        for vis in &link.visuals {
            let color = rgba(vis.rgba.unwrap_or([0.6, 0.6, 0.6, 1.0]));
            let mut add = |mesh, local: Isometry3<f64>, scale| {
                items.push(Item {
                    carrier: Carrier::Link(li),
                    local,
                    scale,
                    mesh,
                    color,
                })
            };
            match &vis.shape {
                Shape::Box(s) => add(cube, vis.pose, *s),
                Shape::Cylinder { radius, length } => {
                    add(cylinder, vis.pose, [*radius, *radius, *length])
                }
                Shape::Sphere(r) => add(sphere, vis.pose, [*r; 3]),
                Shape::Capsule { radius, length } => {
                    add(cylinder, vis.pose, [*radius, *radius, *length]);
                    for z in [-0.5 * length, 0.5 * length] {
                        let cap = vis.pose * Isometry3::translation(0.0, 0.0, z);
                        add(sphere, cap, [*radius; 3]);
                    }
                }
                Shape::Mesh { path, scale } => {
                    let err = |source| RenderError::Mesh {
                        link: link.name.clone(),
                        source,
                    };
                    let pts = crate::sim::mesh::vertices(path, *scale).map_err(err)?;
                    let r = hull(&mut verts, &mut idx, &pts, path).map_err(err)?;
                    add(range(r), vis.pose, [1.0; 3]);
                }
            }
        }
    }
    let t = &scene.table;
    items.push(Item {
        carrier: Carrier::World,
        local: Isometry3::translation(
            t.centre_xy_m[0],
            t.centre_xy_m[1],
            t.top_z_m - 0.5 * t.size_m[2],
        ),
        scale: t.size_m,
        mesh: cube,
        color: [0.55, 0.42, 0.3, 1.0],
    });
    let g = &scene.target;
    items.push(Item {
        carrier: Carrier::World,
        local: Isometry3::translation(g.centre_xy_m[0], g.centre_xy_m[1], t.top_z_m + 0.0005),
        scale: [g.size_xy_m[0], g.size_xy_m[1], 0.001],
        mesh: cube,
        color: [0.15, 0.7, 0.25, 1.0],
    });
    items.push(Item {
        carrier: Carrier::Object,
        local: Isometry3::identity(),
        scale: scene.object.size_m,
        mesh: cube,
        color: [0.2, 0.35, 0.85, 1.0],
    });

    Ok(Geometry { verts, idx, items })
}

/// What [`scene_geometry`] makes.
struct Geometry {
    verts: Vec<Vertex>,
    idx: Vec<u32>,
    items: Vec<Item>,
}

/// The camera's view-projection (wgpu's clip space), turned by `turn` from its rest (in the
/// camera's frame, [`crate::vr::view`]), over the rendered field (the view's, or with a mount
/// its margin wider).
fn view_projection(
    scene: &Scene,
    width: u32,
    height: u32,
    turn: &crate::vr::view::Turn,
) -> Matrix4<f64> {
    let cam = &scene.camera;
    let eye = Point3::from(cam.eye_m);
    let at = Point3::from(cam.look_at_m);
    let view = Isometry3::from_parts(Default::default(), turn.inverse())
        * Isometry3::look_at_rh(&eye, &at, &Vector3::z());
    let proj = Perspective3::new(
        width as f64 / height as f64,
        cam.fields().rendered_fov_y_deg().to_radians(),
        0.01,
        20.0,
    );
    // OpenGL's clip z in [-1, 1] to wgpu's [0, 1].
    let mut gl_to_wgpu = Matrix4::identity();
    gl_to_wgpu[(2, 2)] = 0.5;
    gl_to_wgpu[(2, 3)] = 0.5;
    gl_to_wgpu * proj.to_homogeneous() * view.to_homogeneous()
}

/// The camera's view-projection at rest and the shaders' globals with the lights.
fn camera(scene: &Scene, width: u32, height: u32) -> (Matrix4<f64>, Globals) {
    let view_proj = view_projection(scene, width, height, &Default::default());
    let mut lights = [[0.0f32; 4]; 4];
    for (k, l) in scene.lights.iter().take(4).enumerate() {
        lights[k] = [
            l.direction[0] as f32,
            l.direction[1] as f32,
            l.direction[2] as f32,
            l.intensity as f32,
        ];
    }
    let globals_data = Globals {
        view_proj: to_f32_4x4(&view_proj),
        lights,
        params: [scene.lights.len().min(4) as f32, 0.3, 0.0, 0.0],
    };
    (view_proj, globals_data)
}

/// The bind group layouts: the globals (view-projection, lights) and the background (texture,
/// sampler).
struct Layouts {
    globals: wgpu::BindGroupLayout,
    background: wgpu::BindGroupLayout,
}

impl Layouts {
    fn new(device: &wgpu::Device) -> Self {
        let globals_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("globals"),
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
        let bg_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("background"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        Layouts {
            globals: globals_layout,
            background: bg_layout,
        }
    }
}

/// The two render pipelines: the scene (instanced shapes, depth-tested) and the background
/// (a full-screen triangle behind everything).
fn pipelines(
    device: &wgpu::Device,
    shader: &wgpu::ShaderModule,
    layouts: &Layouts,
) -> (wgpu::RenderPipeline, wgpu::RenderPipeline) {
    let (globals_layout, bg_layout) = (&layouts.globals, &layouts.background);
    let depth_state = |write: bool| wgpu::DepthStencilState {
        format: wgpu::TextureFormat::Depth32Float,
        depth_write_enabled: Some(write),
        depth_compare: Some(if write {
            wgpu::CompareFunction::Less
        } else {
            wgpu::CompareFunction::Always
        }),
        stencil: Default::default(),
        bias: Default::default(),
    };
    let target = [Some(wgpu::ColorTargetState {
        format: wgpu::TextureFormat::Rgba8Unorm,
        blend: None,
        write_mask: wgpu::ColorWrites::ALL,
    })];
    let scene_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("scene"),
        bind_group_layouts: &[Some(globals_layout)],
        immediate_size: 0,
    });
    let vertex_attrs = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
    let instance_attrs = wgpu::vertex_attr_array![
        2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4,
        6 => Float32x4, 7 => Float32x4, 8 => Float32x4, 9 => Float32x4
    ];
    let scene_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("scene"),
        layout: Some(&scene_layout),
        vertex: wgpu::VertexState {
            module: shader,
            entry_point: Some("vs_scene"),
            compilation_options: Default::default(),
            buffers: &[
                Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &vertex_attrs,
                }),
                Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Instance>() as u64,
                    step_mode: wgpu::VertexStepMode::Instance,
                    attributes: &instance_attrs,
                }),
            ],
        },
        primitive: wgpu::PrimitiveState {
            // Unit shapes are wound outwards; negative scales are not used.
            cull_mode: None,
            ..Default::default()
        },
        depth_stencil: Some(depth_state(true)),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState {
            module: shader,
            entry_point: Some("fs_scene"),
            compilation_options: Default::default(),
            targets: &target,
        }),
        multiview_mask: None,
        cache: None,
    });
    let bg_pl_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("background"),
        bind_group_layouts: &[Some(bg_layout)],
        immediate_size: 0,
    });
    let bg_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("background"),
        layout: Some(&bg_pl_layout),
        vertex: wgpu::VertexState {
            module: shader,
            entry_point: Some("vs_bg"),
            compilation_options: Default::default(),
            buffers: &[],
        },
        primitive: Default::default(),
        depth_stencil: Some(depth_state(false)),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState {
            module: shader,
            entry_point: Some("fs_bg"),
            compilation_options: Default::default(),
            targets: &target,
        }),
        multiview_mask: None,
        cache: None,
    });

    (scene_pipeline, bg_pipeline)
}

/// The frame's colour and depth targets and the buffer it is read back through (rows padded to
/// wgpu's copy alignment).
struct Targets {
    color: wgpu::Texture,
    color_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    readback: wgpu::Buffer,
    padded_row: u32,
}

impl Targets {
    fn new(device: &wgpu::Device, width: u32, height: u32) -> Self {
        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let color = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("frame"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba8Unorm,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let depth = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("depth"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let padded_row = (width * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
            * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: padded_row as u64 * height as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let color_view = color.create_view(&Default::default());
        let depth_view = depth.create_view(&Default::default());
        Targets {
            color,
            color_view,
            depth_view,
            readback,
            padded_row,
        }
    }
}

impl Renderer {
    /// A renderer of `scene` (with its arm `model`) at `width` × `height`.
    pub fn new(scene: &Scene, model: &Model, width: u32, height: u32) -> Result<Self, RenderError> {
        if !(16..=8192).contains(&width) || !(16..=8192).contains(&height) {
            return Err(RenderError::Size(width, height));
        }
        let (device, queue, adapter_info) = gpu()?;
        let Geometry { verts, idx, items } = scene_geometry(scene, model)?;
        use wgpu::util::DeviceExt;
        let vertices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("vertices"),
            contents: bytemuck::cast_slice(&verts),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("indices"),
            contents: bytemuck::cast_slice(&idx),
            usage: wgpu::BufferUsages::INDEX,
        });
        let instances = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("instances"),
            size: (items.len().max(1) * std::mem::size_of::<Instance>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });

        let (view_proj, globals_data) = camera(scene, width, height);
        let globals = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("globals"),
            contents: bytemuck::bytes_of(&globals_data),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("teletwin shaders"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let layouts = Layouts::new(&device);
        let (globals_layout, bg_layout) = (&layouts.globals, &layouts.background);
        let globals_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("globals"),
            layout: globals_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: globals.as_entire_binding(),
            }],
        });
        let bg_sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        let (scene_pipeline, bg_pipeline) = pipelines(&device, &shader, &layouts);
        let Targets {
            color,
            color_view,
            depth_view,
            readback,
            padded_row,
        } = Targets::new(&device, width, height);
        let (bg_group, bg_texture) = Self::background_group(
            &device,
            &queue,
            bg_layout,
            &bg_sampler,
            &Image::filled(2, 2, [90, 96, 104, 255]),
        );
        let mut r = Renderer {
            bg_group,
            bg_texture,
            device,
            queue,
            adapter_info,
            width,
            height,
            scene_pipeline,
            bg_pipeline,
            globals_group,
            bg_layout: layouts.background,
            bg_sampler,
            bg_size: (2, 2),
            vertices,
            indices,
            instances,
            color,
            color_view,
            depth_view,
            readback,
            padded_row,
            items,
            world_visible: true,
            view_proj,
            globals,
            globals_data,
            scene: scene.clone(),
            turn: Default::default(),
            scratch: Vec::new(),
        };
        r.scratch.reserve(r.items.len());
        Ok(r)
    }

    fn background_group(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        layout: &wgpu::BindGroupLayout,
        sampler: &wgpu::Sampler,
        image: &Image,
    ) -> (wgpu::BindGroup, wgpu::Texture) {
        let size = wgpu::Extent3d {
            width: image.width.max(1),
            height: image.height.max(1),
            depth_or_array_layers: 1,
        };
        let tex = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("background"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba8Unorm,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        queue.write_texture(
            tex.as_image_copy(),
            &image.data,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(4 * image.width),
                rows_per_image: Some(image.height),
            },
            size,
        );
        let view = tex.create_view(&Default::default());
        let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("background"),
            layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(sampler),
                },
            ],
        });
        (group, tex)
    }

    /// The adapter in use, for the log.
    pub fn adapter(&self) -> &str {
        &self.adapter_info
    }

    /// Draw the table and the target (default), or only the arm and the object: an overlay drawn
    /// over another picture of the same scene (the predictive display's ghost).
    pub fn set_world_visible(&mut self, visible: bool) {
        self.world_visible = visible;
    }

    /// Output size.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Show `image` behind the scene from now on (stretched to the output). A live source calls
    /// this every frame; the texture is rewritten in place, and remade only when the size changes.
    pub fn set_background(&mut self, image: &Image) {
        let n = image.width as usize * image.height as usize * 4;
        if image.width == 0 || image.height == 0 || image.data.len() != n {
            return;
        }
        if (image.width, image.height) != self.bg_size {
            let (group, tex) = Self::background_group(
                &self.device,
                &self.queue,
                &self.bg_layout,
                &self.bg_sampler,
                image,
            );
            self.bg_group = group;
            self.bg_texture = tex;
            self.bg_size = (image.width, image.height);
        } else {
            self.queue.write_texture(
                self.bg_texture.as_image_copy(),
                &image.data,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(4 * image.width),
                    rows_per_image: Some(image.height),
                },
                wgpu::Extent3d {
                    width: image.width,
                    height: image.height,
                    depth_or_array_layers: 1,
                },
            );
        }
    }

    /// Turn the camera by `turn` from its rest (its mount's orientation, [`crate::vr::view`]):
    /// the frames from now on, and [`Renderer::project`], are from there.
    pub fn set_turn(&mut self, turn: &crate::vr::view::Turn) {
        if *turn == self.turn {
            return;
        }
        self.turn = *turn;
        self.view_proj = view_projection(&self.scene, self.width, self.height, turn);
        self.globals_data.view_proj = to_f32_4x4(&self.view_proj);
        self.queue
            .write_buffer(&self.globals, 0, bytemuck::bytes_of(&self.globals_data));
    }

    /// Where a world point lands in the image, pixels (x right, y down), if in front of the
    /// camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        let c = self.view_proj * p.to_homogeneous();
        if c.w <= 1e-9 {
            return None;
        }
        let (x, y) = (c.x / c.w, c.y / c.w);
        Some((
            (x + 1.0) * 0.5 * self.width as f64,
            (1.0 - y) * 0.5 * self.height as f64,
        ))
    }

    /// Draw the twin at `poses` over the background and read the frame back.
    pub fn render(&mut self, poses: &Poses) -> Result<Image, RenderError> {
        self.scratch.clear();
        for it in &self.items {
            let carrier = match it.carrier {
                Carrier::World => Isometry3::identity(),
                Carrier::Link(l) => poses
                    .links
                    .get(l)
                    .copied()
                    .unwrap_or_else(Isometry3::identity),
                Carrier::Object => poses.object,
            };
            let pose = carrier * it.local;
            let s = Matrix4::new_nonuniform_scaling(&Vector3::from(it.scale));
            let model = pose.to_homogeneous() * s;
            let r: Matrix3<f64> = pose.rotation.to_rotation_matrix().into_inner();
            let inv_s = Matrix3::from_diagonal(&Vector3::new(
                1.0 / it.scale[0].max(1e-9),
                1.0 / it.scale[1].max(1e-9),
                1.0 / it.scale[2].max(1e-9),
            ));
            let nm = r * inv_s;
            let mut normal = [[0.0f32; 4]; 3];
            for c in 0..3 {
                for k in 0..3 {
                    normal[c][k] = nm[(k, c)] as f32;
                }
            }
            self.scratch.push(Instance {
                model: to_f32_4x4(&model),
                normal,
                color: it.color,
            });
        }
        self.queue
            .write_buffer(&self.instances, 0, bytemuck::cast_slice(&self.scratch));
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("frame"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &self.color_view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.depth_view,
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
            pass.set_pipeline(&self.bg_pipeline);
            pass.set_bind_group(0, &self.bg_group, &[]);
            pass.draw(0..3, 0..1);
            pass.set_pipeline(&self.scene_pipeline);
            pass.set_bind_group(0, &self.globals_group, &[]);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.set_vertex_buffer(1, self.instances.slice(..));
            pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
            for (k, it) in self.items.iter().enumerate() {
                if !self.world_visible && it.carrier == Carrier::World {
                    continue;
                }
                let m = it.mesh;
                pass.draw_indexed(m.first..m.first + m.count, m.base, k as u32..k as u32 + 1);
            }
        }
        enc.copy_texture_to_buffer(
            self.color.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &self.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.padded_row),
                    rows_per_image: Some(self.height),
                },
            },
            wgpu::Extent3d {
                width: self.width,
                height: self.height,
                depth_or_array_layers: 1,
            },
        );
        self.queue.submit([enc.finish()]);
        let slice = self.readback.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        rx.recv()
            .map_err(|e| RenderError::Readback(e.to_string()))?
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let row = (self.width * 4) as usize;
        let mut data = Vec::with_capacity(row * self.height as usize);
        {
            let mapped = slice
                .get_mapped_range()
                .map_err(|e| RenderError::Readback(e.to_string()))?;
            for y in 0..self.height as usize {
                let o = y * self.padded_row as usize;
                data.extend_from_slice(&mapped[o..o + row]);
            }
        }
        self.readback.unmap();
        Ok(Image {
            width: self.width,
            height: self.height,
            data,
        })
    }
}
