//! Headless batched rendering with wgpu: many poses, each with its own intrinsics (a crop
//! window), drawn as tiles of one atlas in one submission and read back once.
//!
//! On GPUs calls use the graphics pipeline (a viewport and scissor per tile, `raster.rs`). On
//! CPU rasterisers they go to the host path (`host.rs`, see [`DepthMethod`]): the
//! compute-shader rasteriser's algorithm (`compute.rs`) run in Rust on the host's cores, since
//! lavapipe's fixed-function front end costs ~0.5 µs per triangle and view, and its compute
//! invocations 250–450 ns, which dominates when 252 small views are drawn. The compute
//! path's colour calls shade every covered pixel centre as the graphics path's fragment
//! shader does (vertex colour, base-colour texture, head light) and keep the nearest with one
//! 64-bit atomicMax of (1/z, RGBA8) (`shaders/color_compute.wgsl`); devices without 64-bit
//! atomics draw colour with the graphics pipeline. A call where the mesh reaches a view's
//! near plane inside the view goes to the graphics pipeline, which clips.
//!
//! This file owns the public API ([`Renderer`], its configuration, errors and outputs) and the
//! per-call checks that pick a path. The rest: `device.rs` (adapter choice, capabilities),
//! `pipelines.rs` (shaders, layouts, pipelines), `resources.rs` (uploads, view matrices,
//! grown buffers), `readback.rs` (submission, mapping, padded rows) and [`raycast`], the CPU
//! reference ray caster used by the synthesiser and as the independent check in tests. The
//! projection from pinhole intrinsics is in [`crate::geometry`], mesh topology in
//! [`crate::mesh`]; no mesh loading here.

mod compute;
mod device;
mod host;
mod pipelines;
mod raster;
pub mod raycast;
mod readback;
mod resources;

use std::time::Instant;

use glam::Vec3;
use serde::{Deserialize, Serialize};

pub use crate::geometry::clip_from_camera;
use crate::geometry::{Intrinsics, Pose};

use compute::ComputeRaster;
use device::Capabilities;
use pipelines::Pipelines;
use raster::{Atlas, AtlasLayout};
use resources::{GrowableBuffer, ViewUniforms};

/// Bytes per texel of both targets read back (R32Float depth, RGBA8 colour).
const BYTES_PER_TEXEL: u32 = 4;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const ZBUFFER_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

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
    /// `Host` on CPU rasterisers, `Raster` on GPUs.
    #[default]
    Auto,
    /// The graphics pipeline (viewport and scissor per tile).
    Raster,
    /// A compute-shader rasteriser (one invocation per triangle and view, atomic depth; for
    /// colour, atomic depth and colour together). Falls back to `Raster` for a call where a
    /// mesh reaches a view's near plane, and for colour on devices without 64-bit atomics.
    Compute,
    /// The compute rasteriser's algorithm in Rust on the host's cores (`host.rs`), one tile
    /// per task, with no submission or readback. Falls back to `Raster` for a call where a
    /// mesh reaches a view's near plane inside the view.
    Host,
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
    /// Tiles made elsewhere (the CPU point splatter): `depth_m` view-major, `color` the same
    /// length or empty. Panics if the lengths do not fit `count` tiles of `tile_width ×
    /// tile_height`.
    pub fn from_tiles(
        tile_width: u32,
        tile_height: u32,
        count: usize,
        depth_m: Vec<f32>,
        color: Vec<[u8; 4]>,
    ) -> Renders {
        let n = tile_width as usize * tile_height as usize * count;
        assert_eq!(depth_m.len(), n, "depth tiles");
        assert!(color.is_empty() || color.len() == n, "colour tiles");
        Renders {
            tile_width,
            tile_height,
            count,
            depth_m,
            color,
            timings: RenderTimings::default(),
        }
    }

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
    /// The host copy, for [`DepthMethod::Host`]; kept only by a renderer that takes that
    /// path for some kind of call.
    host: Option<std::sync::Arc<host::HostMesh>>,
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

/// The batched headless renderer. Create once; upload meshes; call [`Renderer::render`] many
/// times: targets and buffers are reused and only grow.
pub struct Renderer {
    config: RenderConfig,
    // Kept alive for the device's lifetime.
    _instance: wgpu::Instance,
    adapter_info: wgpu::AdapterInfo,
    device: wgpu::Device,
    queue: wgpu::Queue,
    caps: Capabilities,
    pipelines: Pipelines,
    sampler: wgpu::Sampler,
    white_view: wgpu::TextureView,
    shading: wgpu::Buffer,
    /// Per-view matrices, read by both paths.
    views: ViewUniforms,
    /// The graphics path's views + shading; dropped when the views buffer is replaced.
    frame_group: Option<wgpu::BindGroup>,
    atlas: Option<Atlas>,
    staging: GrowableBuffer,
    allocations: u64,
    compute: ComputeRaster,
}

impl Renderer {
    fn with_device(
        config: RenderConfig,
        instance: wgpu::Instance,
        adapter_info: wgpu::AdapterInfo,
        device: wgpu::Device,
        queue: wgpu::Queue,
    ) -> Result<Renderer, RenderError> {
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipelines = Pipelines::new(&device);
        let compute = ComputeRaster::new(&device);
        let sampler = resources::base_colour_sampler(&device);
        let white_view = resources::white_texture(&device, &queue);
        let shading = resources::shading_buffer(&device, &config);
        let views = ViewUniforms::new(&device);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                stage: "pipeline creation",
                reason: e.to_string(),
            });
        }
        let caps = Capabilities::of(&device);
        Ok(Renderer {
            config,
            _instance: instance,
            adapter_info,
            device,
            queue,
            caps,
            pipelines,
            sampler,
            white_view,
            shading,
            views,
            frame_group: None,
            atlas: None,
            staging: GrowableBuffer::new(
                "staging",
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            ),
            allocations: 0,
            compute,
        })
    }

    pub fn config(&self) -> &RenderConfig {
        &self.config
    }

    /// GPU textures and buffers created by [`Renderer::render`] so far (atlas targets,
    /// staging and view buffers). Constant once warm: a caller can check reuse.
    pub fn allocation_count(&self) -> u64 {
        self.allocations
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
        let layout = AtlasLayout::for_tiles(views.len(), tw, th, self.caps.max_side).ok_or(
            RenderError::AtlasTooLarge {
                count: views.len(),
                tile_width: tw,
                tile_height: th,
                max_side: self.caps.max_side,
            },
        )?;

        let path = self.path_of(mesh, views, opts.color);
        if let (Some(host_mesh), "host") = (mesh.host.as_ref(), path) {
            let params = host::HostParams {
                near_m: self.config.near_m,
                far_m: self.config.far_m,
                ambient: self.config.ambient,
                diffuse: self.config.diffuse,
                cull_back_faces: self.culls(mesh),
                cull_views_outside_frustum: self.config.cull_views_outside_frustum,
                center: mesh.center,
                radius: mesh.radius,
            };
            host::render(host_mesh, views, params, opts.color, out, started);
            return Ok(());
        }
        if path == "compute" {
            return self.render_compute(mesh, views, opts, out, started);
        }
        self.render_raster(mesh, views, layout, opts, out, started)
    }

    /// The path a call of this kind takes when no view has the mesh reaching its near plane:
    /// "host", "compute" or "raster".
    pub fn path_name(&self, color: bool) -> &'static str {
        let method = if color {
            self.config.color_method
        } else {
            self.config.depth_method
        };
        match method {
            DepthMethod::Host => "host",
            DepthMethod::Auto if self.is_cpu() => "host",
            DepthMethod::Compute if !color || self.pipelines.compute.color.is_some() => "compute",
            _ => "raster",
        }
    }

    /// The path a call of `mesh` in `views` takes, as [`Renderer::render`] chooses it:
    /// "host", "compute" or "raster" (the graphics pipeline, which clips, where the mesh
    /// reaches a view's near plane inside the view).
    pub fn path_of(&self, mesh: &GpuMesh, views: &[View], color: bool) -> &'static str {
        if views.is_empty() {
            return self.path_name(color);
        }
        if mesh.host.is_some() && self.use_host(mesh, views, color) {
            "host"
        } else if self.use_compute(mesh, views, color) {
            "compute"
        } else {
            "raster"
        }
    }

    /// Whether a call goes to the host rasteriser: the method for its kind allows it and no
    /// view has the mesh reaching its near plane where it could show (its bounding sphere
    /// beyond the plane, or else every triangle beyond it or outside the view: a long cable
    /// reaches past the camera far outside a crop's narrow view).
    fn use_host(&self, mesh: &GpuMesh, views: &[View], color: bool) -> bool {
        self.path_name(color) == "host"
            && (self.beyond_near_plane(mesh, views)
                || mesh
                    .host
                    .as_ref()
                    .is_some_and(|h| h.near_plane_unseen(views, self.config.near_m)))
    }

    fn culls(&self, mesh: &GpuMesh) -> bool {
        match self.config.cull_back_faces {
            BackFaceCulling::Auto => mesh.closed_outward,
            BackFaceCulling::Always => true,
            BackFaceCulling::Never => false,
        }
    }

    /// Makes the views buffer hold `count` views (capacity doubles); a new buffer drops the
    /// bind groups that name the old one.
    fn ensure_views_capacity(&mut self, count: usize) {
        if self.views.ensure_capacity(&self.device, count) {
            self.allocations += 1;
            // The compute bind groups name the old buffer too.
            self.compute.invalidate_groups();
            self.frame_group = None;
        }
    }

    fn ensure_staging(&mut self, bytes: u64) {
        if self.staging.ensure(&self.device, bytes) {
            self.allocations += 1;
        }
    }
}
