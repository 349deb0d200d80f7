//! What the renderer puts on the device: meshes (vertex, index and attribute buffers, the
//! base-colour texture, their bind groups), the fixed sampler, white texture and shading
//! uniform, the per-view matrices of a call, and [`GrowableBuffer`], the one way a buffer is
//! reused across calls and grown.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use wgpu::util::DeviceExt;

use super::{GpuMesh, RenderConfig, RenderError, Renderer, View, COLOR_FORMAT};
use crate::geometry::clip_from_camera;
use crate::mesh::{closed_and_outward, Mesh};

/// Views the views buffer holds before the first call that needs more.
const INITIAL_VIEW_CAPACITY: usize = 64;

/// Per-vertex attributes, a vertex buffer for the graphics path and storage for the compute
/// shading, which reads them as 6 words (`ATTRIBUTE_WORDS` in `depth_compute.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct VertexAttributes {
    normal: [f32; 3],
    color: [u8; 4],
    uv: [f32; 2],
}

const _: () = assert!(std::mem::size_of::<VertexAttributes>() == 24);

/// One view's matrices as the shaders read them (`views[view]`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ViewUniform {
    clip_from_object: [[f32; 4]; 4],
    camera_from_object: [[f32; 4]; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ShadingUniform {
    ambient: f32,
    diffuse: f32,
    _pad: [f32; 2],
}

/// A buffer reused across calls and replaced by a larger one when a call needs more room
/// (never shrunk; contents are not kept).
pub(super) struct GrowableBuffer {
    label: &'static str,
    usage: wgpu::BufferUsages,
    buffer: Option<wgpu::Buffer>,
}

impl GrowableBuffer {
    /// No buffer until the first [`GrowableBuffer::ensure`].
    pub(super) fn new(label: &'static str, usage: wgpu::BufferUsages) -> GrowableBuffer {
        GrowableBuffer {
            label,
            usage,
            buffer: None,
        }
    }

    /// Makes room for `bytes`: a buffer of exactly `bytes` replaces a missing or smaller one.
    /// Returns whether a buffer was created (bind groups naming the old one are stale).
    pub(super) fn ensure(&mut self, device: &wgpu::Device, bytes: u64) -> bool {
        if self.buffer.as_ref().is_some_and(|b| b.size() >= bytes) {
            return false;
        }
        self.buffer = Some(device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(self.label),
            size: bytes,
            usage: self.usage,
            mapped_at_creation: false,
        }));
        true
    }

    pub(super) fn get(&self) -> Option<&wgpu::Buffer> {
        self.buffer.as_ref()
    }
}

/// The per-view matrices of a call (binding 0 of both paths' frame groups), with the CPU
/// scratch they are assembled in.
pub(super) struct ViewUniforms {
    buffer: GrowableBuffer,
    /// Scratch for per-view uniforms (CPU side, reused).
    scratch: Vec<ViewUniform>,
}

impl ViewUniforms {
    pub(super) fn new(device: &wgpu::Device) -> ViewUniforms {
        let mut buffer = GrowableBuffer::new(
            "views",
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        );
        buffer.ensure(device, view_bytes(INITIAL_VIEW_CAPACITY));
        ViewUniforms {
            buffer,
            scratch: Vec::new(),
        }
    }

    /// Makes room for `count` views (a power of two of them); whether the buffer was replaced.
    pub(super) fn ensure_capacity(&mut self, device: &wgpu::Device, count: usize) -> bool {
        self.buffer
            .ensure(device, view_bytes(count.next_power_of_two()))
    }

    pub(super) fn buffer(&self) -> Option<&wgpu::Buffer> {
        self.buffer.get()
    }

    /// Writes each view's clip-from-object and camera-from-object matrices, in view order.
    pub(super) fn write(
        &mut self,
        queue: &wgpu::Queue,
        views: &[View],
        near_m: f32,
        far_m: f32,
    ) -> Result<(), RenderError> {
        self.scratch.clear();
        for v in views {
            let camera_from_object = v.camera_from_object.to_mat4();
            let clip = clip_from_camera(&v.intrinsics, near_m, far_m) * camera_from_object;
            self.scratch.push(ViewUniform {
                clip_from_object: clip.to_cols_array_2d(),
                camera_from_object: camera_from_object.to_cols_array_2d(),
            });
        }
        let buffer = self.buffer.get().ok_or_else(|| RenderError::Gpu {
            stage: "view upload",
            reason: "views buffer missing".into(),
        })?;
        queue.write_buffer(buffer, 0, bytemuck::cast_slice(&self.scratch));
        Ok(())
    }
}

fn view_bytes(count: usize) -> u64 {
    (count * std::mem::size_of::<ViewUniform>()) as u64
}

/// A bind-group entry naming all of `buffer`.
pub(super) fn buffer_entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
    wgpu::BindGroupEntry {
        binding,
        resource: buffer.as_entire_binding(),
    }
}

pub(super) fn base_colour_sampler(device: &wgpu::Device) -> wgpu::Sampler {
    device.create_sampler(&wgpu::SamplerDescriptor {
        label: Some("base colour"),
        address_mode_u: wgpu::AddressMode::Repeat,
        address_mode_v: wgpu::AddressMode::Repeat,
        mag_filter: wgpu::FilterMode::Linear,
        min_filter: wgpu::FilterMode::Linear,
        ..Default::default()
    })
}

/// Meshes without a texture sample this, so one shader serves both cases.
pub(super) fn white_texture(device: &wgpu::Device, queue: &wgpu::Queue) -> wgpu::TextureView {
    sampled_texture(device, queue, "white", 1, 1, &[255, 255, 255, 255])
}

/// An sRGB RGBA8 texture the shaders sample, `width × height` texels of `rgba`.
fn sampled_texture(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    label: &str,
    width: u32,
    height: u32,
    rgba: &[u8],
) -> wgpu::TextureView {
    let texture = device.create_texture_with_data(
        queue,
        &wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d {
                width,
                height,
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
        rgba,
    );
    texture.create_view(&Default::default())
}

pub(super) fn shading_buffer(device: &wgpu::Device, config: &RenderConfig) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("shading"),
        contents: bytemuck::bytes_of(&ShadingUniform {
            ambient: config.ambient,
            diffuse: config.diffuse,
            _pad: [0.0; 2],
        }),
        usage: wgpu::BufferUsages::UNIFORM,
    })
}

impl Renderer {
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
        let colours: Vec<[u8; 4]> = (0..n)
            .map(|i| {
                mesh.colors
                    .get(i)
                    .map_or([255; 4], |c| [to_u8(c.x), to_u8(c.y), to_u8(c.z), 255])
            })
            .collect();
        let attributes: Vec<VertexAttributes> = (0..n)
            .map(|i| VertexAttributes {
                normal: mesh.normals.get(i).map_or([0.0; 3], |v| v.to_array()),
                color: colours[i],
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
            layout: &self.pipelines.material_layout,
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
            layout: &self.pipelines.compute.geometry_layout,
            entries: &[
                buffer_entry(0, &positions),
                buffer_entry(1, &index_buffer),
                buffer_entry(2, &attributes),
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
            host: [false, true]
                .into_iter()
                .any(|color| self.path_name(color) == "host")
                .then(|| {
                    std::sync::Arc::new(super::host::HostMesh::new(mesh, colours.into_iter()))
                }),
        })
    }

    fn upload_texture(&self, tex: &crate::mesh::Texture) -> Result<wgpu::TextureView, RenderError> {
        let expected = tex.width as usize * tex.height as usize * 4;
        if tex.width == 0
            || tex.height == 0
            || tex.rgba.len() != expected
            || tex.width > self.caps.max_side
            || tex.height > self.caps.max_side
        {
            return Err(RenderError::BadTexture {
                width: tex.width,
                height: tex.height,
                got: tex.rgba.len(),
                expected,
                max_side: self.caps.max_side,
            });
        }
        Ok(sampled_texture(
            &self.device,
            &self.queue,
            "base colour",
            tex.width,
            tex.height,
            &tex.rgba,
        ))
    }
}
