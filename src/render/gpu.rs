//! The wgpu batched renderer: a headless device (a real GPU where there is one, Mesa lavapipe
//! otherwise), one atlas of tiles per call, one submission and one readback.
//!
//! On GPUs calls use the graphics pipeline (a viewport and scissor per tile). On CPU
//! rasterisers they go to a compute-shader rasteriser instead (`shaders/depth_compute.wgsl`,
//! see [`DepthMethod`]): lavapipe's fixed-function front end costs ~0.5 µs per triangle and
//! view, which dominates when 252 small views are drawn. Colour calls there shade every
//! covered pixel centre as the graphics path's fragment shader does (vertex colour,
//! base-colour texture, head light) and keep the nearest with one 64-bit atomicMax of
//! (1/z, RGBA8) (`shaders/color_compute.wgsl`); devices without 64-bit atomics draw colour
//! with the graphics pipeline.
//!
//! Owns device selection, pipelines, the reusable atlas/staging/view buffers and the
//! projection from pinhole intrinsics. Owns no mesh loading (see [`crate::mesh`]).

use std::sync::{Arc, Mutex};
use std::time::Instant;

use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec3, Vec4};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use wgpu::util::DeviceExt;

use crate::geometry::{Intrinsics, Pose};
use crate::mesh::Mesh;

/// Bytes per texel of both targets read back (R32Float depth, RGBA8 colour).
const BYTES_PER_TEXEL: u32 = 4;
/// Vulkan/wgpu rule for `bytes_per_row` of texture ↔ buffer copies.
const ROW_ALIGNMENT: u32 = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const ZBUFFER_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
const SHADER_SOURCE: &str = include_str!("../../shaders/render.wgsl");
const COMPUTE_SHADER_SOURCE: &str = include_str!("../../shaders/depth_compute.wgsl");
/// Appended to [`COMPUTE_SHADER_SOURCE`] for colour calls: it uses that file's setup.
const COLOR_SHADER_SOURCE: &str = include_str!("../../shaders/color_compute.wgsl");
/// What compute colour needs: one 64-bit atomicMax keeps depth and colour together.
const INT64_ATOMICS: wgpu::Features =
    wgpu::Features::SHADER_INT64.union(wgpu::Features::SHADER_INT64_ATOMIC_MIN_MAX);
/// Bytes per pixel of the compute colour buffer (1/z bits and RGBA8 in one u64).
const DEPTH_COLOR_BYTES: u64 = 8;
/// Pixels per parallel task when decoding the compute rasteriser's output.
const PARALLEL_CHUNK: usize = 1 << 16;
/// Invocations per workgroup of the compute rasteriser (`@workgroup_size` in the shader).
const COMPUTE_WORKGROUP: u32 = 64;

/// Errors of the renderer. Nothing here panics on input data.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(
        "no usable graphics adapter; tried: {tried}. On Debian/Ubuntu without a GPU install \
         Mesa's lavapipe (`apt-get install mesa-vulkan-drivers`)"
    )]
    NoAdapter { tried: String },
    #[error("views must share one tile size: view {index} is {width}x{height}, view 0 is {tile_width}x{tile_height}")]
    MixedTileSize {
        index: usize,
        width: u32,
        height: u32,
        tile_width: u32,
        tile_height: u32,
    },
    #[error("view {index} has an empty tile ({width}x{height})")]
    EmptyTile {
        index: usize,
        width: u32,
        height: u32,
    },
    #[error("{count} tiles of {tile_width}x{tile_height} do not fit one atlas of at most {max_side}x{max_side} pixels on this device")]
    AtlasTooLarge {
        count: usize,
        tile_width: u32,
        tile_height: u32,
        max_side: u32,
    },
    #[error("mesh has no triangles or no vertices")]
    EmptyMesh,
    #[error("mesh field `{field}` has {got} entries, expected 0 or {expected} (one per vertex)")]
    AttributeCount {
        field: &'static str,
        got: usize,
        expected: usize,
    },
    #[error(
        "mesh triangle {triangle} refers to vertex {index}, but the mesh has {count} vertices"
    )]
    IndexOutOfRange {
        triangle: usize,
        index: u32,
        count: usize,
    },
    #[error("mesh texture is {width}x{height} but holds {got} bytes (expected {expected}); or it exceeds the device's {max_side} px")]
    BadTexture {
        width: u32,
        height: u32,
        got: usize,
        expected: usize,
        max_side: u32,
    },
    #[error("GPU error during {stage}: {reason}")]
    Gpu { stage: &'static str, reason: String },
}

/// Which kind of adapter to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AdapterPreference {
    /// A real GPU if there is one, else a CPU rasteriser (lavapipe).
    #[default]
    Auto,
    /// Only a real GPU (discrete, integrated or virtual).
    Gpu,
    /// Only a CPU rasteriser (lavapipe): reproducible everywhere.
    Cpu,
}

/// Every tunable of the renderer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RenderConfig {
    /// Near clipping plane (metres, camera z).
    pub near_m: f32,
    /// Far clipping plane (metres, camera z).
    pub far_m: f32,
    /// Shading: colour = albedo · (ambient + diffuse · |n · l|), l towards the camera centre.
    pub ambient: f32,
    pub diffuse: f32,
    pub adapter: AdapterPreference,
    /// Skipping triangles that face away (counter-clockwise seen from outside is front).
    pub cull_back_faces: BackFaceCulling,
    /// Skip a view's draw when the mesh's bounding sphere lies outside its tile's frustum.
    pub cull_views_outside_frustum: bool,
    /// How depth-only calls rasterise.
    pub depth_method: DepthMethod,
    /// How colour calls rasterise (the same choices; textured meshes included).
    pub color_method: DepthMethod,
}

/// When to skip back-facing triangles. Safe only for closed meshes seen from outside, where
/// a back face is always hidden by a front face; it halves the work there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BackFaceCulling {
    /// Cull for meshes that [`Renderer::upload`] finds closed and wound outwards.
    #[default]
    Auto,
    Always,
    Never,
}

/// How calls are drawn ([`RenderConfig::depth_method`] for depth-only calls,
/// [`RenderConfig::color_method`] for colour calls). Both give the same depth (within float
/// rounding), masks that differ only where a pixel centre lies exactly on a silhouette edge,
/// and colour within a level or two (the sRGB encoding is the shader's, not the target's).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DepthMethod {
    /// `Compute` on CPU rasterisers, `Raster` on GPUs.
    #[default]
    Auto,
    /// The graphics pipeline (viewport and scissor per tile).
    Raster,
    /// A compute-shader rasteriser (one invocation per triangle and view, atomic depth; for
    /// colour, atomic depth and colour together). Falls back to `Raster` for a call where a
    /// mesh reaches a view's near plane, and for colour on devices without 64-bit atomics.
    Compute,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            near_m: 0.01,
            far_m: 10.0,
            ambient: 0.35,
            diffuse: 0.65,
            adapter: AdapterPreference::Auto,
            cull_back_faces: BackFaceCulling::Auto,
            cull_views_outside_frustum: true,
            depth_method: DepthMethod::Auto,
            color_method: DepthMethod::Auto,
        }
    }
}

/// What one call produces. Depth and the mask are always produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RenderOptions {
    /// Also shade and read back colour (costs a second target and twice the readback).
    pub color: bool,
    /// How far to run; anything but `Full` is for profiling and returns no pixels.
    pub stage: ProfileStage,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            color: true,
            stage: ProfileStage::Full,
        }
    }
}

impl RenderOptions {
    pub fn depth_only() -> Self {
        Self {
            color: false,
            ..Self::default()
        }
    }
}

/// Where a call stops, to see where the time goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ProfileStage {
    /// Draw and wait; no copy out of the atlas.
    DrawOnly,
    /// Draw, copy the atlas into the staging buffer and wait; no mapping.
    DrawAndCopy,
    /// Everything, pixels returned.
    #[default]
    Full,
}

/// One view to render: the object's pose in the camera and the tile's intrinsics (for a crop
/// window, the crop's own intrinsics; see [`Intrinsics::crop`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub camera_from_object: Pose,
    pub intrinsics: Intrinsics,
}

/// Wall-clock split of one call (milliseconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RenderTimings {
    /// Recording and submitting commands (CPU side).
    pub record_ms: f64,
    /// Waiting for the device: drawing and copying into the staging buffer.
    pub device_ms: f64,
    /// Copying the mapped staging buffer into the returned arrays.
    pub readback_ms: f64,
}

/// The pixels of one call: per view, a `tile_width × tile_height` row-major image.
#[derive(Debug, Clone, Default)]
pub struct Renders {
    pub tile_width: u32,
    pub tile_height: u32,
    count: usize,
    depth_m: Vec<f32>,
    color: Vec<[u8; 4]>,
    pub timings: RenderTimings,
}

impl Renders {
    /// Number of views.
    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    fn pixels(&self) -> usize {
        self.tile_width as usize * self.tile_height as usize
    }

    /// Camera-space z (metres) of view `i`, 0 for background; row-major. Panics if `i >= len()`.
    pub fn depth_m(&self, i: usize) -> &[f32] {
        let n = self.pixels();
        &self.depth_m[i * n..(i + 1) * n]
    }

    /// Depth at pixel (u, v) of view `i` (metres, 0 = background).
    pub fn depth_at(&self, i: usize, u: u32, v: u32) -> f32 {
        self.depth_m(i)[(v * self.tile_width + u) as usize]
    }

    /// Whether colour was rendered in this call.
    pub fn has_color(&self) -> bool {
        !self.color.is_empty()
    }

    /// sRGB RGBA of view `i` (alpha 255 on the object, 0 elsewhere); empty if colour was not
    /// requested. Panics if `i >= len()`.
    pub fn color(&self, i: usize) -> &[[u8; 4]] {
        if self.color.is_empty() {
            return &[];
        }
        let n = self.pixels();
        &self.color[i * n..(i + 1) * n]
    }

    /// Object mask of view `i` (depth > 0), row-major.
    pub fn mask(&self, i: usize) -> Vec<bool> {
        self.depth_m(i).iter().map(|&z| z > 0.0).collect()
    }

    /// All views' depth, view-major (`len() · tile_width · tile_height`).
    pub fn all_depth_m(&self) -> &[f32] {
        &self.depth_m
    }
}

/// A mesh uploaded to one [`Renderer`]'s device. Use it only with that renderer.
#[derive(Clone)]
pub struct GpuMesh {
    positions: wgpu::Buffer,
    attributes: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    material: wgpu::BindGroup,
    /// Positions, indices and attributes as storage, for the compute rasteriser.
    geometry: wgpu::BindGroup,
    /// Has a base-colour texture (the compute shading samples it only then).
    textured: bool,
    /// Bounding sphere in the object frame, for skipping views that cannot see the mesh.
    center: Vec3,
    radius: f32,
    triangle_count: usize,
    /// Every edge shared by exactly two triangles in opposite directions, and positive
    /// volume: back faces are always hidden from outside.
    closed_outward: bool,
}

impl GpuMesh {
    pub fn triangle_count(&self) -> usize {
        self.triangle_count
    }

    /// Whether the mesh is closed and wound counter-clockwise seen from outside (then
    /// [`BackFaceCulling::Auto`] culls).
    pub fn is_closed_outward(&self) -> bool {
        self.closed_outward
    }
}

/// Per-vertex attributes, a vertex buffer for the graphics path and storage for the compute
/// shading, which reads them as 6 words (`ATTRIBUTE_WORDS` in `depth_compute.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct VertexAttributes {
    normal: [f32; 3],
    color: [u8; 4],
    uv: [f32; 2],
}

const _: () = assert!(std::mem::size_of::<VertexAttributes>() == 24);

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ViewUniform {
    clip_from_object: [[f32; 4]; 4],
    camera_from_object: [[f32; 4]; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ComputeParams {
    tile_width: u32,
    tile_height: u32,
    triangle_count: u32,
    cull_back_faces: u32,
    near_m: f32,
    far_m: f32,
    ambient: f32,
    diffuse: f32,
    _pad: [u32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ShadingUniform {
    ambient: f32,
    diffuse: f32,
    _pad: [f32; 2],
}

/// The render targets of the atlas, grown (never shrunk) when a call needs more room.
struct Atlas {
    width: u32,
    height: u32,
    depth_view: wgpu::TextureView,
    depth: wgpu::Texture,
    zbuffer_view: wgpu::TextureView,
    color: Option<(wgpu::Texture, wgpu::TextureView)>,
}

/// Where each tile sits in the atlas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct AtlasLayout {
    columns: u32,
    rows: u32,
}

impl AtlasLayout {
    /// A near-square grid, so that neither side hits the device limit early.
    fn for_tiles(
        count: usize,
        tile_width: u32,
        tile_height: u32,
        max_side: u32,
    ) -> Option<AtlasLayout> {
        let max_columns = (max_side / tile_width).max(1) as usize;
        let columns = ((count as f64).sqrt().ceil() as usize).clamp(1, max_columns);
        let rows = count.div_ceil(columns);
        let fits = columns as u64 * tile_width as u64 <= max_side as u64
            && rows as u64 * tile_height as u64 <= max_side as u64;
        fits.then_some(AtlasLayout {
            columns: columns as u32,
            rows: rows as u32,
        })
    }

    fn origin(&self, i: usize, tile_width: u32, tile_height: u32) -> (u32, u32) {
        let i = i as u32;
        (
            (i % self.columns) * tile_width,
            (i / self.columns) * tile_height,
        )
    }
}

/// The clip-space transform of a pinhole camera with OpenCV axes and pixel centres, for a
/// viewport exactly `width × height` pixels.
///
/// A camera point projecting to (u, v) by [`Intrinsics::project`] lands at framebuffer
/// position (u + 0.5, v + 0.5) inside the viewport, the centre of pixel (u, v), because the
/// rasteriser samples pixel (u, v) at its centre u + 0.5. NDC y points up, image v down.
/// Depth maps [near, far] to [0, 1]; clip w is the camera z.
pub fn clip_from_camera(k: &Intrinsics, near_m: f32, far_m: f32) -> Mat4 {
    let w = k.width as f32;
    let h = k.height as f32;
    let depth_scale = far_m / (far_m - near_m);
    Mat4::from_cols(
        Vec4::new(2.0 * k.fx / w, 0.0, 0.0, 0.0),
        Vec4::new(0.0, -2.0 * k.fy / h, 0.0, 0.0),
        Vec4::new(
            2.0 * (k.cx + 0.5) / w - 1.0,
            1.0 - 2.0 * (k.cy + 0.5) / h,
            depth_scale,
            1.0,
        ),
        Vec4::new(0.0, 0.0, -near_m * depth_scale, 0.0),
    )
}

/// Whether a sphere (camera frame) lies entirely outside the tile's frustum.
fn sphere_outside_frustum(center: Vec3, radius: f32, k: &Intrinsics, near: f32, far: f32) -> bool {
    if center.z + radius < near || center.z - radius > far {
        return true;
    }
    // Side planes through the camera centre and the outer pixel edges (u = -0.5, w - 0.5).
    let left = (-0.5 - k.cx) / k.fx;
    let right = (k.width as f32 - 0.5 - k.cx) / k.fx;
    let top = (-0.5 - k.cy) / k.fy;
    let bottom = (k.height as f32 - 0.5 - k.cy) / k.fy;
    // Signed distance to the plane x = a z is (x - a z) / sqrt(1 + a²), positive inside.
    let outside = |coord: f32, a: f32, sign: f32| {
        sign * (coord - a * center.z) < -radius * (1.0 + a * a).sqrt()
    };
    outside(center.x, left, 1.0)
        || outside(center.x, right, -1.0)
        || outside(center.y, top, 1.0)
        || outside(center.y, bottom, -1.0)
}

/// The batched headless renderer. Create once; upload meshes; call [`Renderer::render`] many
/// times: targets and buffers are reused and only grow.
pub struct Renderer {
    config: RenderConfig,
    // Kept alive for the device's lifetime.
    _instance: wgpu::Instance,
    adapter_info: wgpu::AdapterInfo,
    device: wgpu::Device,
    queue: wgpu::Queue,
    max_side: u32,
    /// Indexed by whether back faces are culled.
    depth_pipeline: [wgpu::RenderPipeline; 2],
    color_pipeline: [wgpu::RenderPipeline; 2],
    frame_layout: wgpu::BindGroupLayout,
    material_layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    white_view: wgpu::TextureView,
    shading: wgpu::Buffer,
    views_buffer: wgpu::Buffer,
    views_capacity: usize,
    frame_group: wgpu::BindGroup,
    atlas: Option<Atlas>,
    staging: Option<wgpu::Buffer>,
    /// Scratch for per-view uniforms (CPU side, reused).
    view_scratch: Vec<ViewUniform>,
    allocations: u64,
    compute: ComputeRaster,
}

/// The compute rasteriser's pipelines and its reusable buffers.
struct ComputeRaster {
    pipeline: wgpu::ComputePipeline,
    frame_layout: wgpu::BindGroupLayout,
    geometry_layout: wgpu::BindGroupLayout,
    params: wgpu::Buffer,
    depth_bits: Option<wgpu::Buffer>,
    /// Views + params + depth; dropped when any of its buffers is replaced.
    frame_group: Option<wgpu::BindGroup>,
    /// None where the device has no 64-bit atomics (colour then takes the raster path).
    color: Option<ComputeColor>,
    max_storage_bytes: u64,
}

/// The compute rasteriser's colour pass (`rasterize_color` in `shaders/color_compute.wgsl`).
struct ComputeColor {
    /// Indexed by whether the mesh is textured (the shader's `TEXTURED` constant).
    pipelines: [wgpu::ComputePipeline; 2],
    frame_layout: wgpu::BindGroupLayout,
    /// Per pixel, (1/z bits << 32) | RGBA8.
    depth_color: Option<wgpu::Buffer>,
    /// Views + params + depth_color; dropped likewise.
    frame_group: Option<wgpu::BindGroup>,
}

fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn buffer_entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
    wgpu::BindGroupEntry {
        binding,
        resource: buffer.as_entire_binding(),
    }
}

fn uniform_entry(binding: u32, visibility: wgpu::ShaderStages) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl ComputeRaster {
    /// `material_layout` is the graphics path's (texture + sampler), visible to compute too,
    /// so that one material bind group per mesh serves both paths.
    fn new(device: &wgpu::Device, material_layout: &wgpu::BindGroupLayout) -> ComputeRaster {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("depth_compute.wgsl"),
            source: wgpu::ShaderSource::Wgsl(COMPUTE_SHADER_SOURCE.into()),
        });
        let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("compute frame"),
            entries: &[
                storage_entry(0, true),
                uniform_entry(1, wgpu::ShaderStages::COMPUTE),
                storage_entry(2, false),
            ],
        });
        let geometry_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("compute geometry"),
            entries: &[
                storage_entry(0, true),
                storage_entry(1, true),
                storage_entry(2, true),
            ],
        });
        let pipeline = |module: &wgpu::ShaderModule,
                        layouts: &[Option<&wgpu::BindGroupLayout>],
                        entry,
                        constants: &[(&str, f64)]| {
            let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(entry),
                bind_group_layouts: layouts,
                immediate_size: 0,
            });
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&layout),
                module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants,
                    ..Default::default()
                },
                cache: None,
            })
        };
        let depth_pipeline = pipeline(
            &module,
            &[Some(&frame_layout), Some(&geometry_layout)],
            "rasterize",
            &[],
        );
        let color = device.features().contains(INT64_ATOMICS).then(|| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some("depth_compute.wgsl + color_compute.wgsl"),
                source: wgpu::ShaderSource::Wgsl(
                    format!("{COMPUTE_SHADER_SOURCE}\n{COLOR_SHADER_SOURCE}").into(),
                ),
            });
            let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some("compute colour frame"),
                entries: &[
                    storage_entry(0, true),
                    uniform_entry(1, wgpu::ShaderStages::COMPUTE),
                    storage_entry(5, false),
                ],
            });
            let layouts = [
                Some(&frame_layout),
                Some(&geometry_layout),
                Some(material_layout),
            ];
            let pipelines = [0.0, 1.0].map(|textured| {
                pipeline(
                    &module,
                    &layouts,
                    "rasterize_color",
                    &[("TEXTURED", textured)],
                )
            });
            ComputeColor {
                pipelines,
                frame_layout,
                depth_color: None,
                frame_group: None,
            }
        });
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("compute params"),
            size: std::mem::size_of::<ComputeParams>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let limits = device.limits();
        ComputeRaster {
            pipeline: depth_pipeline,
            frame_layout,
            geometry_layout,
            params,
            depth_bits: None,
            frame_group: None,
            color,
            max_storage_bytes: limits
                .max_storage_buffer_binding_size
                .min(limits.max_buffer_size),
        }
    }

    /// Forgets the bind groups (a buffer they name was replaced).
    fn invalidate_groups(&mut self) {
        self.frame_group = None;
        if let Some(c) = self.color.as_mut() {
            c.frame_group = None;
        }
    }
}

fn set_runtime_dir_default() {
    // Mesa's Vulkan loader path warns (and some drivers fail) without it; headless CI has none.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        let dir = std::env::temp_dir();
        // SAFETY-free in edition 2021; done before any thread of ours reads the environment.
        std::env::set_var("XDG_RUNTIME_DIR", dir);
    }
}

fn device_rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!(
        "{} ({:?}, {:?}, driver {} {})",
        info.name, info.device_type, info.backend, info.driver, info.driver_info
    )
}

impl Renderer {
    /// Opens a device: the best real GPU, else lavapipe (Vulkan on the CPU), as
    /// `config.adapter` allows. GL is not used: llvmpipe's GL cannot render to R32Float.
    pub fn new(config: RenderConfig) -> Result<Renderer, RenderError> {
        set_runtime_dir_default();
        let backends = wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12;
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
        adapters.sort_by_key(|a| device_rank(a.get_info().device_type));
        let mut tried = Vec::new();
        if adapters.is_empty() {
            tried.push(format!(
                "no adapter on backends {backends:?} (no Vulkan driver found)"
            ));
        }
        for adapter in adapters {
            let info = adapter.get_info();
            let is_cpu = info.device_type == wgpu::DeviceType::Cpu;
            let wanted = match config.adapter {
                AdapterPreference::Auto => true,
                AdapterPreference::Gpu => !is_cpu,
                AdapterPreference::Cpu => is_cpu,
            };
            if !wanted {
                tried.push(format!(
                    "{}: skipped by preference {:?}",
                    describe(&info),
                    config.adapter
                ));
                continue;
            }
            let renderable = adapter
                .get_texture_format_features(DEPTH_FORMAT)
                .allowed_usages
                .contains(wgpu::TextureUsages::RENDER_ATTACHMENT);
            if !renderable {
                tried.push(format!("{}: cannot render to R32Float", describe(&info)));
                continue;
            }
            let desc = wgpu::DeviceDescriptor {
                label: Some("partpose render"),
                // 64-bit atomics let colour calls use the compute rasteriser.
                required_features: adapter.features() & INT64_ATOMICS,
                required_limits: adapter.limits(),
                ..Default::default()
            };
            match pollster::block_on(adapter.request_device(&desc)) {
                Ok((device, queue)) => {
                    return Self::with_device(config, instance, info, device, queue);
                }
                Err(e) => tried.push(format!("{}: {e}", describe(&info))),
            }
        }
        Err(RenderError::NoAdapter {
            tried: tried.join("; "),
        })
    }

    fn with_device(
        config: RenderConfig,
        instance: wgpu::Instance,
        adapter_info: wgpu::AdapterInfo,
        device: wgpu::Device,
        queue: wgpu::Queue,
    ) -> Result<Renderer, RenderError> {
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER_SOURCE.into()),
        });
        let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("frame"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: true },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
            ],
        });
        let material_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("material"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT | wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT | wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let depth_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("depth"),
            bind_group_layouts: &[Some(&frame_layout)],
            immediate_size: 0,
        });
        let color_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("color"),
            bind_group_layouts: &[Some(&frame_layout), Some(&material_layout)],
            immediate_size: 0,
        });
        let primitive = wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            front_face: wgpu::FrontFace::Ccw,
            cull_mode: None,
            ..Default::default()
        };
        let depth_stencil = wgpu::DepthStencilState {
            format: ZBUFFER_FORMAT,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: wgpu::StencilState::default(),
            bias: wgpu::DepthBiasState::default(),
        };
        let position_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<[f32; 3]>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3],
        };
        let attribute_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<VertexAttributes>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![1 => Float32x3, 2 => Unorm8x4, 3 => Float32x2],
        };
        let depth_pipeline = |cull: bool| {
            let primitive = wgpu::PrimitiveState {
                cull_mode: cull.then_some(wgpu::Face::Back),
                ..primitive
            };
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("depth"),
                layout: Some(&depth_layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some("vs_depth"),
                    compilation_options: Default::default(),
                    buffers: &[Some(position_layout.clone())],
                },
                primitive,
                depth_stencil: Some(depth_stencil.clone()),
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some("fs_depth"),
                    compilation_options: Default::default(),
                    targets: &[Some(DEPTH_FORMAT.into())],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let color_pipeline = |cull: bool| {
            let primitive = wgpu::PrimitiveState {
                cull_mode: cull.then_some(wgpu::Face::Back),
                ..primitive
            };
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("color"),
                layout: Some(&color_layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some("vs_color"),
                    compilation_options: Default::default(),
                    buffers: &[
                        Some(position_layout.clone()),
                        Some(attribute_layout.clone()),
                    ],
                },
                primitive,
                depth_stencil: Some(depth_stencil.clone()),
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some("fs_color"),
                    compilation_options: Default::default(),
                    targets: &[Some(DEPTH_FORMAT.into()), Some(COLOR_FORMAT.into())],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let depth_pipeline = [depth_pipeline(false), depth_pipeline(true)];
        let color_pipeline = [color_pipeline(false), color_pipeline(true)];
        let compute = ComputeRaster::new(&device, &material_layout);
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("base colour"),
            address_mode_u: wgpu::AddressMode::Repeat,
            address_mode_v: wgpu::AddressMode::Repeat,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        // Meshes without a texture sample this, so one shader serves both cases.
        let white = device.create_texture_with_data(
            &queue,
            &wgpu::TextureDescriptor {
                label: Some("white"),
                size: wgpu::Extent3d {
                    width: 1,
                    height: 1,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: COLOR_FORMAT,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            },
            wgpu::util::TextureDataOrder::LayerMajor,
            &[255, 255, 255, 255],
        );
        let white_view = white.create_view(&Default::default());
        let shading = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("shading"),
            contents: bytemuck::bytes_of(&ShadingUniform {
                ambient: config.ambient,
                diffuse: config.diffuse,
                _pad: [0.0; 2],
            }),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let views_capacity = 64;
        let views_buffer = Self::create_views_buffer(&device, views_capacity);
        let frame_group = Self::create_frame_group(&device, &frame_layout, &views_buffer, &shading);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                stage: "pipeline creation",
                reason: e.to_string(),
            });
        }
        let max_side = device.limits().max_texture_dimension_2d;
        Ok(Renderer {
            config,
            _instance: instance,
            adapter_info,
            device,
            queue,
            max_side,
            depth_pipeline,
            color_pipeline,
            frame_layout,
            material_layout,
            sampler,
            white_view,
            shading,
            views_buffer,
            views_capacity,
            frame_group,
            atlas: None,
            staging: None,
            view_scratch: Vec::new(),
            allocations: 0,
            compute,
        })
    }

    fn create_views_buffer(device: &wgpu::Device, capacity: usize) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("views"),
            size: (capacity * std::mem::size_of::<ViewUniform>()) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    fn create_frame_group(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        views: &wgpu::Buffer,
        shading: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("frame"),
            layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: views.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: shading.as_entire_binding(),
                },
            ],
        })
    }

    /// A one-line description of the adapter in use (name, type, backend, driver).
    pub fn adapter_info(&self) -> String {
        describe(&self.adapter_info)
    }

    /// Whether colour calls go to the compute rasteriser (when their views keep the mesh
    /// beyond the near plane): [`RenderConfig::color_method`] allows it and the device has
    /// 64-bit atomics.
    pub fn color_on_compute(&self) -> bool {
        let wanted = match self.config.color_method {
            DepthMethod::Raster => false,
            DepthMethod::Compute => true,
            DepthMethod::Auto => self.is_cpu(),
        };
        wanted && self.compute.color.is_some()
    }

    /// Whether rendering runs on a CPU rasteriser (lavapipe).
    pub fn is_cpu(&self) -> bool {
        self.adapter_info.device_type == wgpu::DeviceType::Cpu
    }

    pub fn config(&self) -> &RenderConfig {
        &self.config
    }

    /// GPU textures and buffers created by [`Renderer::render`] so far (atlas targets,
    /// staging and view buffers). Constant once warm: a caller can check reuse.
    pub fn allocation_count(&self) -> u64 {
        self.allocations
    }

    /// Largest atlas side (pixels) this device allows.
    pub fn max_atlas_side(&self) -> u32 {
        self.max_side
    }

    /// Uploads a mesh: positions, normals, vertex colours (white if none) and the base-colour
    /// texture (sampled at `uvs`, (0, 0) = the top-left of texture row 0) if it has one.
    pub fn upload(&mut self, mesh: &Mesh) -> Result<GpuMesh, RenderError> {
        let n = mesh.positions.len();
        if n == 0 || mesh.triangles.is_empty() {
            return Err(RenderError::EmptyMesh);
        }
        for (field, got) in [
            ("normals", mesh.normals.len()),
            ("colors", mesh.colors.len()),
            ("uvs", mesh.uvs.len()),
        ] {
            if got != 0 && got != n {
                return Err(RenderError::AttributeCount {
                    field,
                    got,
                    expected: n,
                });
            }
        }
        let mut indices = Vec::with_capacity(mesh.triangles.len() * 3);
        for (t, tri) in mesh.triangles.iter().enumerate() {
            for &index in tri {
                if index as usize >= n {
                    return Err(RenderError::IndexOutOfRange {
                        triangle: t,
                        index,
                        count: n,
                    });
                }
                indices.push(index);
            }
        }
        let positions: Vec<[f32; 3]> = mesh.positions.iter().map(|p| p.to_array()).collect();
        let to_u8 = |c: f32| (c.clamp(0.0, 1.0) * 255.0).round() as u8;
        let attributes: Vec<VertexAttributes> = (0..n)
            .map(|i| VertexAttributes {
                normal: mesh.normals.get(i).map_or([0.0; 3], |v| v.to_array()),
                color: mesh
                    .colors
                    .get(i)
                    .map_or([255; 4], |c| [to_u8(c.x), to_u8(c.y), to_u8(c.z), 255]),
                uv: mesh.uvs.get(i).map_or([0.0; 2], |v| v.to_array()),
            })
            .collect();
        let (lo, hi) = mesh.positions.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), p| (lo.min(*p), hi.max(*p)),
        );
        let center = (lo + hi) * 0.5;
        let radius = mesh
            .positions
            .iter()
            .map(|p| p.distance(center))
            .fold(0.0f32, f32::max);

        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let buffer = |label, contents: &[u8], usage| {
            self.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some(label),
                    contents,
                    usage,
                })
        };
        let positions = buffer(
            "positions",
            bytemuck::cast_slice(&positions),
            wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::STORAGE,
        );
        let attributes = buffer(
            "attributes",
            bytemuck::cast_slice(&attributes),
            wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::STORAGE,
        );
        let index_buffer = buffer(
            "indices",
            bytemuck::cast_slice(&indices),
            wgpu::BufferUsages::INDEX | wgpu::BufferUsages::STORAGE,
        );
        let texture_view = match (&mesh.texture, mesh.uvs.is_empty()) {
            (Some(tex), false) => Some(self.upload_texture(tex)?),
            _ => None,
        };
        let material = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("material"),
            layout: &self.material_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(
                        texture_view.as_ref().unwrap_or(&self.white_view),
                    ),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(&self.sampler),
                },
            ],
        });
        let geometry = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("geometry"),
            layout: &self.compute.geometry_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: positions.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: index_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: attributes.as_entire_binding(),
                },
            ],
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                stage: "mesh upload",
                reason: e.to_string(),
            });
        }
        Ok(GpuMesh {
            positions,
            attributes,
            indices: index_buffer,
            index_count: indices.len() as u32,
            material,
            geometry,
            textured: texture_view.is_some(),
            center,
            radius,
            triangle_count: mesh.triangles.len(),
            closed_outward: closed_and_outward(mesh),
        })
    }

    fn upload_texture(&self, tex: &crate::mesh::Texture) -> Result<wgpu::TextureView, RenderError> {
        let expected = tex.width as usize * tex.height as usize * 4;
        if tex.width == 0
            || tex.height == 0
            || tex.rgba.len() != expected
            || tex.width > self.max_side
            || tex.height > self.max_side
        {
            return Err(RenderError::BadTexture {
                width: tex.width,
                height: tex.height,
                got: tex.rgba.len(),
                expected,
                max_side: self.max_side,
            });
        }
        let texture = self.device.create_texture_with_data(
            &self.queue,
            &wgpu::TextureDescriptor {
                label: Some("base colour"),
                size: wgpu::Extent3d {
                    width: tex.width,
                    height: tex.height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: COLOR_FORMAT,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            },
            wgpu::util::TextureDataOrder::LayerMajor,
            &tex.rgba,
        );
        Ok(texture.create_view(&Default::default()))
    }

    /// Renders `mesh` in every view (one tile each) in one submission and one readback.
    pub fn render(
        &mut self,
        mesh: &GpuMesh,
        views: &[View],
        opts: RenderOptions,
    ) -> Result<Renders, RenderError> {
        let mut out = Renders::default();
        self.render_into(mesh, views, opts, &mut out)?;
        Ok(out)
    }

    /// As [`Renderer::render`], reusing `out`'s CPU arrays.
    pub fn render_into(
        &mut self,
        mesh: &GpuMesh,
        views: &[View],
        opts: RenderOptions,
        out: &mut Renders,
    ) -> Result<(), RenderError> {
        let started = Instant::now();
        out.count = 0;
        out.depth_m.clear();
        out.color.clear();
        out.timings = RenderTimings::default();
        let Some(first) = views.first() else {
            out.tile_width = 0;
            out.tile_height = 0;
            return Ok(());
        };
        let (tw, th) = (first.intrinsics.width, first.intrinsics.height);
        for (index, v) in views.iter().enumerate() {
            let (width, height) = (v.intrinsics.width, v.intrinsics.height);
            if width == 0 || height == 0 {
                return Err(RenderError::EmptyTile {
                    index,
                    width,
                    height,
                });
            }
            if (width, height) != (tw, th) {
                return Err(RenderError::MixedTileSize {
                    index,
                    width,
                    height,
                    tile_width: tw,
                    tile_height: th,
                });
            }
        }
        let layout = AtlasLayout::for_tiles(views.len(), tw, th, self.max_side).ok_or(
            RenderError::AtlasTooLarge {
                count: views.len(),
                tile_width: tw,
                tile_height: th,
                max_side: self.max_side,
            },
        )?;

        if self.use_compute(mesh, views, opts.color) {
            return self.render_compute(mesh, views, opts, out, started);
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        self.ensure_atlas(layout.columns * tw, layout.rows * th, opts.color);
        self.ensure_views_capacity(views.len());
        let row_bytes = (tw * BYTES_PER_TEXEL).next_multiple_of(ROW_ALIGNMENT);
        let tile_bytes = row_bytes as u64 * th as u64;
        let plane_bytes = tile_bytes * views.len() as u64;
        let total_bytes = if opts.color {
            plane_bytes * 2
        } else {
            plane_bytes
        };
        self.ensure_staging(total_bytes);

        // Per-view matrices; views that cannot see the mesh are not drawn.
        self.view_scratch.clear();
        let mut drawn = Vec::with_capacity(views.len());
        for (i, v) in views.iter().enumerate() {
            let camera_from_object = v.camera_from_object.to_mat4();
            let clip = clip_from_camera(&v.intrinsics, self.config.near_m, self.config.far_m)
                * camera_from_object;
            self.view_scratch.push(ViewUniform {
                clip_from_object: clip.to_cols_array_2d(),
                camera_from_object: camera_from_object.to_cols_array_2d(),
            });
            let center = v.camera_from_object.transform_point(mesh.center);
            let visible = !self.config.cull_views_outside_frustum
                || !sphere_outside_frustum(
                    center,
                    mesh.radius,
                    &v.intrinsics,
                    self.config.near_m,
                    self.config.far_m,
                );
            if visible {
                drawn.push(i);
            }
        }
        self.queue.write_buffer(
            &self.views_buffer,
            0,
            bytemuck::cast_slice(&self.view_scratch),
        );

        let (Some(atlas), Some(staging)) = (self.atlas.as_ref(), self.staging.as_ref()) else {
            return Err(RenderError::Gpu {
                stage: "atlas allocation",
                reason: "atlas or staging buffer missing".into(),
            });
        };
        let color_target = if opts.color {
            atlas.color.as_ref()
        } else {
            None
        };
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("render batch"),
            });
        {
            let clear = wgpu::Operations {
                load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                store: wgpu::StoreOp::Store,
            };
            let mut attachments = vec![Some(wgpu::RenderPassColorAttachment {
                view: &atlas.depth_view,
                depth_slice: None,
                resolve_target: None,
                ops: clear,
            })];
            if let Some((_, view)) = color_target {
                attachments.push(Some(wgpu::RenderPassColorAttachment {
                    view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: clear,
                }));
            }
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("tiles"),
                color_attachments: &attachments,
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &atlas.zbuffer_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        // Visibility only: the z-buffer is never read back.
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            let cull = self.culls(mesh) as usize;
            if color_target.is_some() {
                pass.set_pipeline(&self.color_pipeline[cull]);
                pass.set_bind_group(1, &mesh.material, &[]);
                pass.set_vertex_buffer(1, mesh.attributes.slice(..));
            } else {
                pass.set_pipeline(&self.depth_pipeline[cull]);
            }
            pass.set_bind_group(0, &self.frame_group, &[]);
            pass.set_vertex_buffer(0, mesh.positions.slice(..));
            pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
            for &i in &drawn {
                let (x, y) = layout.origin(i, tw, th);
                pass.set_viewport(x as f32, y as f32, tw as f32, th as f32, 0.0, 1.0);
                pass.set_scissor_rect(x, y, tw, th);
                let instance = i as u32;
                pass.draw_indexed(0..mesh.index_count, 0, instance..instance + 1);
            }
        }
        if opts.stage != ProfileStage::DrawOnly {
            // One copy per tile so that the staging buffer holds tiles contiguously.
            let mut planes = vec![(&atlas.depth, 0u64)];
            if let Some((texture, _)) = color_target {
                planes.push((texture, plane_bytes));
            }
            for (texture, base) in planes {
                for i in 0..views.len() {
                    let (x, y) = layout.origin(i, tw, th);
                    encoder.copy_texture_to_buffer(
                        wgpu::TexelCopyTextureInfo {
                            texture,
                            mip_level: 0,
                            origin: wgpu::Origin3d { x, y, z: 0 },
                            aspect: wgpu::TextureAspect::All,
                        },
                        wgpu::TexelCopyBufferInfo {
                            buffer: staging,
                            layout: wgpu::TexelCopyBufferLayout {
                                offset: base + i as u64 * tile_bytes,
                                bytes_per_row: Some(row_bytes),
                                rows_per_image: Some(th),
                            },
                        },
                        wgpu::Extent3d {
                            width: tw,
                            height: th,
                            depth_or_array_layers: 1,
                        },
                    );
                }
            }
        }
        let slice = staging.slice(0..total_bytes);
        let Some(waited) = self.submit_and_map(
            encoder,
            scope,
            ["recording", "drawing"],
            opts,
            &slice,
            started,
            out,
        )?
        else {
            return Ok(());
        };
        {
            let bytes = slice.get_mapped_range().map_err(|e| RenderError::Gpu {
                stage: "reading the staging buffer",
                reason: e.to_string(),
            })?;
            let pixels = tw as usize * th as usize;
            out.depth_m.resize(pixels * views.len(), 0.0);
            unpack_rows(
                &bytes[..plane_bytes as usize],
                bytemuck::cast_slice_mut(&mut out.depth_m),
                tw,
                th,
                row_bytes,
            );
            if opts.color {
                out.color.resize(pixels * views.len(), [0; 4]);
                unpack_rows(
                    &bytes[plane_bytes as usize..total_bytes as usize],
                    bytemuck::cast_slice_mut(&mut out.color),
                    tw,
                    th,
                    row_bytes,
                );
            }
        }
        staging.unmap();
        out.tile_width = tw;
        out.tile_height = th;
        out.count = views.len();
        out.timings.readback_ms = ms(waited, Instant::now());
        Ok(())
    }

    fn culls(&self, mesh: &GpuMesh) -> bool {
        match self.config.cull_back_faces {
            BackFaceCulling::Auto => mesh.closed_outward,
            BackFaceCulling::Always => true,
            BackFaceCulling::Never => false,
        }
    }

    /// Whether a call goes to the compute rasteriser: the method for its kind allows it, for
    /// colour the device has 64-bit atomics, the output fits one storage buffer, the dispatch fits,
    /// and no view has the mesh reaching its near plane (the compute path does not clip).
    fn use_compute(&self, mesh: &GpuMesh, views: &[View], color: bool) -> bool {
        let method = if color {
            self.config.color_method
        } else {
            self.config.depth_method
        };
        let wanted = match method {
            DepthMethod::Raster => false,
            DepthMethod::Compute => true,
            DepthMethod::Auto => self.is_cpu(),
        };
        let max_groups = self.device.limits().max_compute_workgroups_per_dimension as u64;
        let bytes = views.len() as u64
            * views[0].intrinsics.width as u64
            * views[0].intrinsics.height as u64
            * BYTES_PER_TEXEL as u64;
        let triangles = (mesh.index_count / 3) as u64;
        let bytes = if color {
            bytes / BYTES_PER_TEXEL as u64 * DEPTH_COLOR_BYTES
        } else {
            bytes
        };
        wanted
            && (!color || self.compute.color.is_some())
            && bytes <= self.compute.max_storage_bytes
            && triangles.div_ceil(COMPUTE_WORKGROUP as u64) <= max_groups
            && (views.len() as u64) <= max_groups
            && views.iter().all(|v| {
                let center = v.camera_from_object.transform_point(mesh.center);
                // In front of the near plane, or out of view altogether (then every triangle
                // is skipped or falls outside the tile, as the raster pipeline would have it).
                center.z - mesh.radius > self.config.near_m
                    || sphere_outside_frustum(
                        center,
                        mesh.radius,
                        &v.intrinsics,
                        self.config.near_m,
                        self.config.far_m,
                    )
            })
    }

    /// A call on the compute rasteriser: clear, one dispatch over (triangles × views) (depth,
    /// or depth and colour together), one copy into the staging buffer, one readback. Tiles
    /// are stored tightly, view-major.
    fn render_compute(
        &mut self,
        mesh: &GpuMesh,
        views: &[View],
        opts: RenderOptions,
        out: &mut Renders,
        started: Instant,
    ) -> Result<(), RenderError> {
        let (tw, th) = (views[0].intrinsics.width, views[0].intrinsics.height);
        let pixels = views.len() * tw as usize * th as usize;
        let bytes = pixels as u64
            * if opts.color {
                DEPTH_COLOR_BYTES
            } else {
                BYTES_PER_TEXEL as u64
            };
        let cull = self.culls(mesh);
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        self.ensure_views_capacity(views.len());
        self.ensure_staging(bytes);
        self.ensure_compute_buffer(bytes, opts.color);
        let missing = || RenderError::Gpu {
            stage: "compute buffers",
            reason: "output or staging buffer missing".into(),
        };
        let staging = self.staging.as_ref().ok_or_else(missing)?;
        // The output buffer, its bind group and the pipeline of this kind of call.
        let (output, frame_group, pipeline) = if opts.color {
            let color = self.compute.color.as_mut().ok_or_else(missing)?;
            let output = color.depth_color.as_ref().ok_or_else(missing)?;
            let group = color.frame_group.get_or_insert_with(|| {
                self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("compute colour frame"),
                    layout: &color.frame_layout,
                    entries: &[
                        buffer_entry(0, &self.views_buffer),
                        buffer_entry(1, &self.compute.params),
                        buffer_entry(5, output),
                    ],
                })
            });
            (output, &*group, &color.pipelines[mesh.textured as usize])
        } else {
            let output = self.compute.depth_bits.as_ref().ok_or_else(missing)?;
            let group = self.compute.frame_group.get_or_insert_with(|| {
                self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("compute frame"),
                    layout: &self.compute.frame_layout,
                    entries: &[
                        buffer_entry(0, &self.views_buffer),
                        buffer_entry(1, &self.compute.params),
                        buffer_entry(2, output),
                    ],
                })
            });
            (output, &*group, &self.compute.pipeline)
        };
        self.view_scratch.clear();
        for v in views {
            let camera_from_object = v.camera_from_object.to_mat4();
            let clip = clip_from_camera(&v.intrinsics, self.config.near_m, self.config.far_m)
                * camera_from_object;
            self.view_scratch.push(ViewUniform {
                clip_from_object: clip.to_cols_array_2d(),
                camera_from_object: camera_from_object.to_cols_array_2d(),
            });
        }
        self.queue.write_buffer(
            &self.views_buffer,
            0,
            bytemuck::cast_slice(&self.view_scratch),
        );
        let triangles = mesh.index_count / 3;
        self.queue.write_buffer(
            &self.compute.params,
            0,
            bytemuck::bytes_of(&ComputeParams {
                tile_width: tw,
                tile_height: th,
                triangle_count: triangles,
                cull_back_faces: cull as u32,
                near_m: self.config.near_m,
                far_m: self.config.far_m,
                ambient: self.config.ambient,
                diffuse: self.config.diffuse,
                _pad: [0; 4],
            }),
        );
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("compute batch"),
            });
        encoder.clear_buffer(output, 0, Some(bytes));
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("rasterize"),
                timestamp_writes: None,
            });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, frame_group, &[]);
            pass.set_bind_group(1, &mesh.geometry, &[]);
            if opts.color {
                pass.set_bind_group(2, &mesh.material, &[]);
            }
            pass.dispatch_workgroups(triangles.div_ceil(COMPUTE_WORKGROUP), views.len() as u32, 1);
        }
        if opts.stage != ProfileStage::DrawOnly {
            encoder.copy_buffer_to_buffer(output, 0, staging, 0, bytes);
        }
        let slice = staging.slice(0..bytes);
        let Some(waited) = self.submit_and_map(
            encoder,
            scope,
            ["recording (compute)", "compute rasterisation"],
            opts,
            &slice,
            started,
            out,
        )?
        else {
            return Ok(());
        };
        {
            let mapped = slice.get_mapped_range().map_err(|e| RenderError::Gpu {
                stage: "reading the staging buffer",
                reason: e.to_string(),
            })?;
            let inverse = |inv: f32| if inv > 0.0 { 1.0 / inv } else { 0.0 };
            out.depth_m.resize(pixels, 0.0);
            if opts.color {
                // 1/z in the high word (0 = background), RGBA8 little-endian in the low one.
                let src = bytemuck::cast_slice::<u8, u64>(&mapped);
                out.color.resize(pixels, [0; 4]);
                out.depth_m
                    .par_chunks_mut(PARALLEL_CHUNK)
                    .zip(out.color.par_chunks_mut(PARALLEL_CHUNK))
                    .zip(src.par_chunks(PARALLEL_CHUNK))
                    .for_each(|((depth, color), src)| {
                        for ((z, c), &v) in depth.iter_mut().zip(color).zip(src) {
                            *z = inverse(f32::from_bits((v >> 32) as u32));
                            *c = (v as u32).to_le_bytes();
                        }
                    });
            } else {
                // The shader stores 1/z (0 = background): invert while copying, in parallel.
                let src = bytemuck::cast_slice::<u8, f32>(&mapped);
                out.depth_m
                    .par_chunks_mut(PARALLEL_CHUNK)
                    .zip(src.par_chunks(PARALLEL_CHUNK))
                    .for_each(|(depth, src)| {
                        for (z, &inv) in depth.iter_mut().zip(src) {
                            *z = inverse(inv);
                        }
                    });
            }
        }
        staging.unmap();
        out.tile_width = tw;
        out.tile_height = th;
        out.count = views.len();
        out.timings.readback_ms = ms(waited, Instant::now());
        Ok(())
    }

    /// Grows the compute rasteriser's output buffer for this kind of call to `bytes`.
    fn ensure_compute_buffer(&mut self, bytes: u64, color: bool) {
        let slot = if color {
            match self.compute.color.as_mut() {
                Some(c) => &mut c.depth_color,
                None => return,
            }
        } else {
            &mut self.compute.depth_bits
        };
        if slot.as_ref().is_some_and(|b| b.size() >= bytes) {
            return;
        }
        self.allocations += 1;
        *slot = Some(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(if color {
                "compute depth and colour"
            } else {
                "compute depth"
            }),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        }));
        self.compute.invalidate_groups();
    }

    /// Submits the recorded work, checks it for validation errors and records the timings.
    /// For a full call it maps `slice` and returns when the pixels are readable; a profiling
    /// call stops after the device has finished (`None`). `stages` names the recording and
    /// the device work in errors.
    #[allow(clippy::too_many_arguments)]
    fn submit_and_map(
        &self,
        encoder: wgpu::CommandEncoder,
        scope: wgpu::ErrorScopeGuard,
        stages: [&'static str; 2],
        opts: RenderOptions,
        slice: &wgpu::BufferSlice<'_>,
        started: Instant,
        out: &mut Renders,
    ) -> Result<Option<Instant>, RenderError> {
        self.queue.submit([encoder.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                stage: stages[0],
                reason: e.to_string(),
            });
        }
        let submitted = Instant::now();
        out.timings.record_ms = ms(started, submitted);
        if opts.stage != ProfileStage::Full {
            self.wait(stages[1])?;
            out.timings.device_ms = ms(submitted, Instant::now());
            return Ok(None);
        }
        map_and_wait(&self.device, slice)?;
        let waited = Instant::now();
        out.timings.device_ms = ms(submitted, waited);
        Ok(Some(waited))
    }

    fn wait(&self, stage: &'static str) -> Result<(), RenderError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| RenderError::Gpu {
                stage,
                reason: e.to_string(),
            })
    }

    fn ensure_atlas(&mut self, width: u32, height: u32, color: bool) {
        let fits = self
            .atlas
            .as_ref()
            .is_some_and(|a| a.width >= width && a.height >= height);
        if !fits {
            let (w, h) = match &self.atlas {
                Some(a) => (a.width.max(width), a.height.max(height)),
                None => (width, height),
            };
            let had_color = self.atlas.as_ref().is_some_and(|a| a.color.is_some());
            let depth = self.target(w, h, DEPTH_FORMAT, "depth atlas");
            let zbuffer = self.target(w, h, ZBUFFER_FORMAT, "z-buffer");
            self.atlas = Some(Atlas {
                width: w,
                height: h,
                depth_view: depth.create_view(&Default::default()),
                depth,
                zbuffer_view: zbuffer.create_view(&Default::default()),
                color: None,
            });
            if had_color {
                self.ensure_color_target();
            }
        }
        if color {
            self.ensure_color_target();
        }
    }

    fn ensure_color_target(&mut self) {
        let Some((w, h)) = self
            .atlas
            .as_ref()
            .filter(|a| a.color.is_none())
            .map(|a| (a.width, a.height))
        else {
            return;
        };
        let texture = self.target(w, h, COLOR_FORMAT, "colour atlas");
        let view = texture.create_view(&Default::default());
        if let Some(a) = self.atlas.as_mut() {
            a.color = Some((texture, view));
        }
    }

    fn target(
        &mut self,
        width: u32,
        height: u32,
        format: wgpu::TextureFormat,
        label: &str,
    ) -> wgpu::Texture {
        self.allocations += 1;
        let mut usage = wgpu::TextureUsages::RENDER_ATTACHMENT;
        if format != ZBUFFER_FORMAT {
            usage |= wgpu::TextureUsages::COPY_SRC;
        }
        self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage,
            view_formats: &[],
        })
    }

    fn ensure_views_capacity(&mut self, count: usize) {
        if count <= self.views_capacity {
            return;
        }
        self.allocations += 1;
        self.views_capacity = count.next_power_of_two();
        self.views_buffer = Self::create_views_buffer(&self.device, self.views_capacity);
        // The compute bind groups name the old buffer too.
        self.compute.invalidate_groups();
        self.frame_group = Self::create_frame_group(
            &self.device,
            &self.frame_layout,
            &self.views_buffer,
            &self.shading,
        );
    }

    fn ensure_staging(&mut self, bytes: u64) {
        if self.staging.as_ref().is_some_and(|b| b.size() >= bytes) {
            return;
        }
        self.allocations += 1;
        self.staging = Some(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("staging"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        }));
    }
}

/// Whether every directed edge appears once and its reverse once (a closed, consistently
/// wound surface) and the enclosed signed volume is positive (wound outwards).
/// Vertices are welded by exact position first: flat-shaded meshes split vertices per face.
fn closed_and_outward(mesh: &Mesh) -> bool {
    let mut ids = std::collections::HashMap::new();
    let welded: Vec<u32> = mesh
        .positions
        .iter()
        .map(|p| {
            let next = ids.len() as u32;
            *ids.entry(p.to_array().map(f32::to_bits)).or_insert(next)
        })
        .collect();
    let w = |i: u32| welded[i as usize];
    let mut edges: Vec<(u32, u32)> = mesh
        .triangles
        .iter()
        .flat_map(|t| [(w(t[0]), w(t[1])), (w(t[1]), w(t[2])), (w(t[2]), w(t[0]))])
        .collect();
    edges.sort_unstable();
    let unique = edges.windows(2).all(|w| w[0] != w[1]);
    let paired = unique
        && edges
            .iter()
            .all(|&(a, b)| edges.binary_search(&(b, a)).is_ok());
    let volume: f32 = mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            a.dot(b.cross(c))
        })
        .sum();
    paired && volume > 0.0
}

/// Maps `slice` for reading and blocks until the device is done and the map has happened.
fn map_and_wait(device: &wgpu::Device, slice: &wgpu::BufferSlice<'_>) -> Result<(), RenderError> {
    let mapped: Arc<Mutex<Option<Result<(), wgpu::BufferAsyncError>>>> = Arc::new(Mutex::new(None));
    let slot = Arc::clone(&mapped);
    slice.map_async(wgpu::MapMode::Read, move |r| {
        if let Ok(mut s) = slot.lock() {
            *s = Some(r);
        }
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| RenderError::Gpu {
            stage: "waiting for the device",
            reason: e.to_string(),
        })?;
    let result = mapped.lock().ok().and_then(|mut s| s.take());
    match result {
        Some(Ok(())) => Ok(()),
        Some(Err(e)) => Err(RenderError::Gpu {
            stage: "mapping the staging buffer",
            reason: e.to_string(),
        }),
        None => Err(RenderError::Gpu {
            stage: "mapping the staging buffer",
            reason: "the map callback did not run after the wait".into(),
        }),
    }
}

/// Copies tiles of `th` rows of `row_bytes` (padded) into tightly packed rows.
fn unpack_rows(src: &[u8], dst: &mut [u8], tw: u32, th: u32, row_bytes: u32) {
    let tight = (tw * BYTES_PER_TEXEL) as usize;
    let padded = row_bytes as usize;
    if tight == padded {
        dst.copy_from_slice(&src[..dst.len()]);
        return;
    }
    for (row_out, row_in) in dst.chunks_exact_mut(tight).zip(src.chunks_exact(padded)) {
        row_out.copy_from_slice(&row_in[..tight]);
    }
    let _ = th;
}

fn ms(a: Instant, b: Instant) -> f64 {
    (b - a).as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec2;

    #[test]
    fn projection_puts_projected_points_at_pixel_centres() {
        let k = Intrinsics::new(300.0, 310.0, 63.25, 60.75, 128, 120);
        let m = clip_from_camera(&k, 0.01, 10.0);
        for p in [Vec3::new(0.01, -0.02, 0.3), Vec3::new(-0.05, 0.04, 0.7)] {
            let uv = k.project(p).unwrap_or(Vec2::ZERO);
            let clip = m * p.extend(1.0);
            let ndc = clip.truncate() / clip.w;
            // wgpu viewport: x_fb = (ndc.x + 1)/2 · w, y_fb = (1 - ndc.y)/2 · h.
            let fb = Vec2::new((ndc.x + 1.0) * 0.5 * 128.0, (1.0 - ndc.y) * 0.5 * 120.0);
            assert!(
                (fb - (uv + Vec2::splat(0.5))).length() < 1e-3,
                "{fb} vs {uv}"
            );
            assert!((clip.w - p.z).abs() < 1e-6);
            assert!(ndc.z > 0.0 && ndc.z < 1.0);
        }
        let near = m * Vec4::new(0.0, 0.0, 0.01, 1.0);
        let far = m * Vec4::new(0.0, 0.0, 10.0, 1.0);
        assert!((near.z / near.w).abs() < 1e-6);
        assert!((far.z / far.w - 1.0).abs() < 1e-6);
    }

    #[test]
    fn atlas_layout_is_near_square_and_bounded() {
        let l = AtlasLayout::for_tiles(252, 128, 128, 8192).unwrap();
        assert_eq!((l.columns, l.rows), (16, 16));
        assert_eq!(l.origin(17, 128, 128), (128, 128));
        let narrow = AtlasLayout::for_tiles(100, 1000, 10, 4096).unwrap();
        assert_eq!(narrow.columns, 4);
        assert_eq!(narrow.rows, 25);
        assert!(AtlasLayout::for_tiles(1000, 512, 512, 4096).is_none());
    }

    #[test]
    fn frustum_test_keeps_visible_and_drops_hidden_spheres() {
        let k = Intrinsics::new(300.0, 300.0, 63.5, 63.5, 128, 128);
        assert!(!sphere_outside_frustum(
            Vec3::new(0.0, 0.0, 0.3),
            0.05,
            &k,
            0.01,
            10.0
        ));
        // Just off the right edge (x/z = 0.213 at the edge), but the radius reaches in.
        assert!(!sphere_outside_frustum(
            Vec3::new(0.08, 0.0, 0.3),
            0.02,
            &k,
            0.01,
            10.0
        ));
        assert!(sphere_outside_frustum(
            Vec3::new(0.2, 0.0, 0.3),
            0.02,
            &k,
            0.01,
            10.0
        ));
        assert!(sphere_outside_frustum(
            Vec3::new(0.0, 0.0, -0.3),
            0.05,
            &k,
            0.01,
            10.0
        ));
    }
}
