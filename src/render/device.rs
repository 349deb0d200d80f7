//! Adapter and device choice (the best real GPU, else lavapipe) and what the chosen device
//! allows: atlas side, storage buffer size, workgroup count, 64-bit atomics.

use super::{AdapterPreference, RenderConfig, RenderError, Renderer, DEPTH_FORMAT};

/// What compute colour needs: one 64-bit atomicMax keeps depth and colour together.
pub(super) const INT64_ATOMICS: wgpu::Features =
    wgpu::Features::SHADER_INT64.union(wgpu::Features::SHADER_INT64_ATOMIC_MIN_MAX);

/// The limits of one device that the renderer checks calls against.
pub(super) struct Capabilities {
    /// Largest atlas side (pixels).
    pub(super) max_side: u32,
    /// Largest buffer one storage binding may hold.
    pub(super) max_storage_bytes: u64,
    /// Largest workgroup count along one dispatch dimension.
    pub(super) max_workgroups: u64,
}

impl Capabilities {
    pub(super) fn of(device: &wgpu::Device) -> Capabilities {
        let limits = device.limits();
        Capabilities {
            max_side: limits.max_texture_dimension_2d,
            max_storage_bytes: limits
                .max_storage_buffer_binding_size
                .min(limits.max_buffer_size),
            max_workgroups: limits.max_compute_workgroups_per_dimension as u64,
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

/// Opens the first adapter, best first, that `preference` allows, renders to R32Float and
/// gives a device; or says what was tried.
fn open(
    preference: AdapterPreference,
) -> Result<(wgpu::Instance, wgpu::AdapterInfo, wgpu::Device, wgpu::Queue), RenderError> {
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
        let wanted = match preference {
            AdapterPreference::Auto => true,
            AdapterPreference::Gpu => !is_cpu,
            AdapterPreference::Cpu => is_cpu,
        };
        if !wanted {
            tried.push(format!(
                "{}: skipped by preference {:?}",
                describe(&info),
                preference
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
                return Ok((instance, info, device, queue));
            }
            Err(e) => tried.push(format!("{}: {e}", describe(&info))),
        }
    }
    Err(RenderError::NoAdapter {
        tried: tried.join("; "),
    })
}

impl Renderer {
    /// Opens a device: the best real GPU, else lavapipe (Vulkan on the CPU), as
    /// `config.adapter` allows. GL is not used: llvmpipe's GL cannot render to R32Float.
    pub fn new(config: RenderConfig) -> Result<Renderer, RenderError> {
        let (instance, info, device, queue) = open(config.adapter)?;
        Self::with_device(config, instance, info, device, queue)
    }

    /// A one-line description of the adapter in use (name, type, backend, driver).
    pub fn adapter_info(&self) -> String {
        describe(&self.adapter_info)
    }

    /// Whether rendering runs on a CPU rasteriser (lavapipe).
    pub fn is_cpu(&self) -> bool {
        self.adapter_info.device_type == wgpu::DeviceType::Cpu
    }

    /// Largest atlas side (pixels) this device allows.
    pub fn max_atlas_side(&self) -> u32 {
        self.caps.max_side
    }
}
