//! The compute path: a compute-shader rasteriser for CPU devices (one invocation per triangle
//! and view, atomic 1/z, or 1/z and colour in one 64-bit atomic), its output buffers and
//! bind groups, the choice of which calls it takes, and decoding its output.

use std::time::Instant;

use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;

use super::readback::Staged;
use super::resources::{buffer_entry, GrowableBuffer};
use super::{
    DepthMethod, GpuMesh, ProfileStage, RenderError, RenderOptions, Renderer, Renders, View,
    BYTES_PER_TEXEL,
};
use crate::geometry::sphere_outside_frustum;

/// Bytes per pixel of the compute colour buffer (1/z bits and RGBA8 in one u64).
const DEPTH_COLOR_BYTES: u64 = 8;
/// Pixels per parallel task when decoding the compute rasteriser's output.
const PARALLEL_CHUNK: usize = 1 << 16;
/// Invocations per workgroup of the compute rasteriser (`@workgroup_size` in the shader).
const COMPUTE_WORKGROUP: u32 = 64;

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

/// The compute rasteriser's reusable buffers and bind groups (its pipelines are
/// [`super::pipelines::ComputePipelines`]).
pub(super) struct ComputeRaster {
    params: wgpu::Buffer,
    /// Per pixel, 1/z bits.
    depth_bits: GrowableBuffer,
    /// Views + params + depth; dropped when any of its buffers is replaced.
    frame_group: Option<wgpu::BindGroup>,
    /// Per pixel, (1/z bits << 32) | RGBA8; only where the device has 64-bit atomics.
    depth_color: GrowableBuffer,
    /// Views + params + depth_color; dropped likewise.
    color_frame_group: Option<wgpu::BindGroup>,
}

impl ComputeRaster {
    pub(super) fn new(device: &wgpu::Device) -> ComputeRaster {
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("compute params"),
            size: std::mem::size_of::<ComputeParams>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let output = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST;
        ComputeRaster {
            params,
            depth_bits: GrowableBuffer::new("compute depth", output),
            frame_group: None,
            depth_color: GrowableBuffer::new("compute depth and colour", output),
            color_frame_group: None,
        }
    }

    /// Forgets the bind groups (a buffer they name was replaced).
    pub(super) fn invalidate_groups(&mut self) {
        self.frame_group = None;
        self.color_frame_group = None;
    }
}

impl Renderer {
    /// Whether colour calls forced to [`DepthMethod::Compute`] go to the compute rasteriser
    /// (when their views keep the mesh beyond the near plane): the device has 64-bit atomics.
    pub fn color_on_compute(&self) -> bool {
        let wanted = match self.config.color_method {
            DepthMethod::Raster | DepthMethod::Host => false,
            DepthMethod::Compute => true,
            DepthMethod::Auto => self.is_cpu(),
        };
        wanted && self.pipelines.compute.color.is_some()
    }

    /// Whether a call goes to the compute rasteriser: the method for its kind allows it, for
    /// colour the device has 64-bit atomics, the output fits one storage buffer, the dispatch fits,
    /// and no view has the mesh reaching its near plane (the compute path does not clip).
    pub(super) fn use_compute(&self, mesh: &GpuMesh, views: &[View], color: bool) -> bool {
        let method = if color {
            self.config.color_method
        } else {
            self.config.depth_method
        };
        let wanted = match method {
            DepthMethod::Raster | DepthMethod::Host => false,
            DepthMethod::Compute => true,
            DepthMethod::Auto => self.is_cpu(),
        };
        let max_groups = self.caps.max_workgroups;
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
            && (!color || self.pipelines.compute.color.is_some())
            && bytes <= self.caps.max_storage_bytes
            && triangles.div_ceil(COMPUTE_WORKGROUP as u64) <= max_groups
            && (views.len() as u64) <= max_groups
            && self.beyond_near_plane(mesh, views)
    }

    /// Whether every view keeps `mesh` in front of its near plane or out of view altogether
    /// (then every triangle is skipped or falls outside the tile, as the raster pipeline would
    /// have it): the compute and host rasterisers do not clip.
    pub(super) fn beyond_near_plane(&self, mesh: &GpuMesh, views: &[View]) -> bool {
        views.iter().all(|v| {
            let center = v.camera_from_object.transform_point(mesh.center);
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
    pub(super) fn render_compute(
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
        let staging = self.staging.get().ok_or_else(missing)?;
        let views_buffer = self.views.buffer().ok_or_else(missing)?;
        // The output buffer, its bind group and the pipeline of this kind of call.
        let (output, frame_group, pipeline) = if opts.color {
            let color = self.pipelines.compute.color.as_ref().ok_or_else(missing)?;
            let output = self.compute.depth_color.get().ok_or_else(missing)?;
            let group = self.compute.color_frame_group.get_or_insert_with(|| {
                self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("compute colour frame"),
                    layout: &color.frame_layout,
                    entries: &[
                        buffer_entry(0, views_buffer),
                        buffer_entry(1, &self.compute.params),
                        buffer_entry(5, output),
                    ],
                })
            });
            (output, &*group, &color.pipelines[mesh.textured as usize])
        } else {
            let output = self.compute.depth_bits.get().ok_or_else(missing)?;
            let group = self.compute.frame_group.get_or_insert_with(|| {
                self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("compute frame"),
                    layout: &self.pipelines.compute.frame_layout,
                    entries: &[
                        buffer_entry(0, views_buffer),
                        buffer_entry(1, &self.compute.params),
                        buffer_entry(2, output),
                    ],
                })
            });
            (output, &*group, &self.pipelines.compute.depth)
        };
        self.views
            .write(&self.queue, views, self.config.near_m, self.config.far_m)?;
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
        let staged = Staged::new(staging, bytes, views);
        self.submit_and_read(
            encoder,
            scope,
            ["recording (compute)", "compute rasterisation"],
            opts,
            started,
            staged,
            out,
            |mapped, out| {
                let inverse = |inv: f32| if inv > 0.0 { 1.0 / inv } else { 0.0 };
                out.depth_m.resize(pixels, 0.0);
                if opts.color {
                    // 1/z in the high word (0 = background), RGBA8 little-endian in the low one.
                    let src = bytemuck::cast_slice::<u8, u64>(mapped);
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
                    let src = bytemuck::cast_slice::<u8, f32>(mapped);
                    out.depth_m
                        .par_chunks_mut(PARALLEL_CHUNK)
                        .zip(src.par_chunks(PARALLEL_CHUNK))
                        .for_each(|(depth, src)| {
                            for (z, &inv) in depth.iter_mut().zip(src) {
                                *z = inverse(inv);
                            }
                        });
                }
            },
        )
    }

    /// Grows the compute rasteriser's output buffer for this kind of call to `bytes`.
    fn ensure_compute_buffer(&mut self, bytes: u64, color: bool) {
        let slot = if color {
            if self.pipelines.compute.color.is_none() {
                return;
            }
            &mut self.compute.depth_color
        } else {
            &mut self.compute.depth_bits
        };
        if slot.ensure(&self.device, bytes) {
            self.allocations += 1;
            self.compute.invalidate_groups();
        }
    }
}
