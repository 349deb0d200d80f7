//! Shader modules (`shaders/*.wgsl`), bind-group layouts and pipelines of both paths, created
//! once per device.

use super::device::INT64_ATOMICS;
use super::resources::VertexAttributes;
use super::{COLOR_FORMAT, DEPTH_FORMAT, ZBUFFER_FORMAT};

const SHADER_SOURCE: &str = include_str!("../../shaders/render.wgsl");
const COMPUTE_SHADER_SOURCE: &str = include_str!("../../shaders/depth_compute.wgsl");
/// Appended to [`COMPUTE_SHADER_SOURCE`] for colour calls: it uses that file's setup.
const COLOR_SHADER_SOURCE: &str = include_str!("../../shaders/color_compute.wgsl");

/// Every pipeline and layout of one device.
pub(super) struct Pipelines {
    /// Graphics depth and colour, indexed by whether back faces are culled.
    pub(super) depth: [wgpu::RenderPipeline; 2],
    pub(super) color: [wgpu::RenderPipeline; 2],
    /// Graphics views + shading.
    pub(super) frame_layout: wgpu::BindGroupLayout,
    /// Base-colour texture + sampler, visible to compute too, so that one material bind group
    /// per mesh serves both paths.
    pub(super) material_layout: wgpu::BindGroupLayout,
    pub(super) compute: ComputePipelines,
}

/// The compute rasteriser's pipelines (`shaders/depth_compute.wgsl`).
pub(super) struct ComputePipelines {
    pub(super) depth: wgpu::ComputePipeline,
    /// Views + params + depth.
    pub(super) frame_layout: wgpu::BindGroupLayout,
    /// Positions, indices and attributes as storage.
    pub(super) geometry_layout: wgpu::BindGroupLayout,
    /// None where the device has no 64-bit atomics (colour then takes the raster path).
    pub(super) color: Option<ComputeColorPipelines>,
}

/// The compute rasteriser's colour pass (`rasterize_color` in `shaders/color_compute.wgsl`).
pub(super) struct ComputeColorPipelines {
    /// Indexed by whether the mesh is textured (the shader's `TEXTURED` constant).
    pub(super) pipelines: [wgpu::ComputePipeline; 2],
    /// Views + params + depth_color.
    pub(super) frame_layout: wgpu::BindGroupLayout,
}

fn storage_entry(
    binding: u32,
    visibility: wgpu::ShaderStages,
    read_only: bool,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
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

impl Pipelines {
    pub(super) fn new(device: &wgpu::Device) -> Pipelines {
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER_SOURCE.into()),
        });
        let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("frame"),
            entries: &[
                storage_entry(0, wgpu::ShaderStages::VERTEX, true),
                uniform_entry(1, wgpu::ShaderStages::FRAGMENT),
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
        // One graphics pipeline: `entries` are the vertex and fragment entry points.
        let pipeline = |label,
                        layout,
                        entries: [&str; 2],
                        buffers: &[Option<wgpu::VertexBufferLayout>],
                        targets: &[Option<wgpu::ColorTargetState>],
                        cull: bool| {
            let primitive = wgpu::PrimitiveState {
                cull_mode: cull.then_some(wgpu::Face::Back),
                ..primitive
            };
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some(entries[0]),
                    compilation_options: Default::default(),
                    buffers,
                },
                primitive,
                depth_stencil: Some(depth_stencil.clone()),
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(entries[1]),
                    compilation_options: Default::default(),
                    targets,
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let depth_buffers = [Some(position_layout.clone())];
        let depth_targets = [Some(DEPTH_FORMAT.into())];
        let depth_pipeline = [false, true].map(|cull| {
            pipeline(
                "depth",
                &depth_layout,
                ["vs_depth", "fs_depth"],
                &depth_buffers,
                &depth_targets,
                cull,
            )
        });
        let color_buffers = [Some(position_layout), Some(attribute_layout)];
        let color_targets = [Some(DEPTH_FORMAT.into()), Some(COLOR_FORMAT.into())];
        let color_pipeline = [false, true].map(|cull| {
            pipeline(
                "color",
                &color_layout,
                ["vs_color", "fs_color"],
                &color_buffers,
                &color_targets,
                cull,
            )
        });
        let compute = ComputePipelines::new(device, &material_layout);
        Pipelines {
            depth: depth_pipeline,
            color: color_pipeline,
            frame_layout,
            material_layout,
            compute,
        }
    }
}

impl ComputePipelines {
    /// `material_layout` is the graphics path's (texture + sampler), visible to compute too,
    /// so that one material bind group per mesh serves both paths.
    fn new(device: &wgpu::Device, material_layout: &wgpu::BindGroupLayout) -> ComputePipelines {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("depth_compute.wgsl"),
            source: wgpu::ShaderSource::Wgsl(COMPUTE_SHADER_SOURCE.into()),
        });
        let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("compute frame"),
            entries: &[
                storage_entry(0, wgpu::ShaderStages::COMPUTE, true),
                uniform_entry(1, wgpu::ShaderStages::COMPUTE),
                storage_entry(2, wgpu::ShaderStages::COMPUTE, false),
            ],
        });
        let geometry_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("compute geometry"),
            entries: &[
                storage_entry(0, wgpu::ShaderStages::COMPUTE, true),
                storage_entry(1, wgpu::ShaderStages::COMPUTE, true),
                storage_entry(2, wgpu::ShaderStages::COMPUTE, true),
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
                    storage_entry(0, wgpu::ShaderStages::COMPUTE, true),
                    uniform_entry(1, wgpu::ShaderStages::COMPUTE),
                    storage_entry(5, wgpu::ShaderStages::COMPUTE, false),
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
            ComputeColorPipelines {
                pipelines,
                frame_layout,
            }
        });
        ComputePipelines {
            depth: depth_pipeline,
            frame_layout,
            geometry_layout,
            color,
        }
    }
}
