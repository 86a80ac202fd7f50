//! The graphics adapter: which backend to use ([`AdapterChoice`]), the adapters found, the
//! ranking that picks one (a hardware GPU first), and the device opened on it.

use std::sync::{Arc, Mutex};

use serde::Serialize;

use super::driver_lock::gpu_access;
use super::error::{RenderError, ADAPTER_ENV};
use crate::config::CameraConfig;

/// Which backend to render with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AdapterChoice {
    /// The best adapter found (hardware GPU first; see [`Renderer::with_adapter`](super::Renderer::with_adapter)).
    Auto,
    /// OpenGL (ES) through EGL (llvmpipe on a machine without a GPU).
    Gl,
    /// Vulkan (lavapipe on a machine without a GPU).
    Vulkan,
}

impl AdapterChoice {
    /// Parses `auto`, `gl` or `vulkan` (case-insensitive); `source_name` names the origin in the error.
    pub fn parse(value: &str, source_name: &'static str) -> Result<Self, RenderError> {
        match value.trim().to_ascii_lowercase().as_str() {
            "" | "auto" => Ok(Self::Auto),
            "gl" | "gles" | "opengl" => Ok(Self::Gl),
            "vulkan" | "vk" => Ok(Self::Vulkan),
            _ => Err(RenderError::BadAdapterChoice {
                value: value.into(),
                source_name,
            }),
        }
    }

    /// The choice for a camera: `ENDOTWIN_ADAPTER` if set, else `camera.adapter`.
    pub fn from_env_or(camera: &CameraConfig) -> Result<Self, RenderError> {
        match std::env::var(ADAPTER_ENV) {
            Ok(v) if !v.trim().is_empty() => Self::parse(&v, ADAPTER_ENV),
            _ => Self::parse(&camera.adapter, "camera.adapter"),
        }
    }

    fn backends(self) -> wgpu::Backends {
        match self {
            Self::Auto => wgpu::Backends::GL | wgpu::Backends::VULKAN,
            Self::Gl => wgpu::Backends::GL,
            Self::Vulkan => wgpu::Backends::VULKAN,
        }
    }
}

/// A description of the adapter in use.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AdapterDescription {
    /// The adapter's name (e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`).
    pub name: String,
    /// `gl` or `vulkan`.
    pub backend: String,
    /// `cpu`, `discrete_gpu`, ...
    pub device_type: String,
    /// Driver and driver information.
    pub driver: String,
}

impl std::fmt::Display for AdapterDescription {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}, {})", self.name, self.backend, self.device_type)
    }
}

pub(super) fn describe(info: &wgpu::AdapterInfo) -> AdapterDescription {
    let backend = match info.backend {
        wgpu::Backend::Gl => "gl".to_string(),
        wgpu::Backend::Vulkan => "vulkan".to_string(),
        b => format!("{b:?}").to_ascii_lowercase(),
    };
    let device_type = match info.device_type {
        wgpu::DeviceType::Cpu => "cpu",
        wgpu::DeviceType::DiscreteGpu => "discrete_gpu",
        wgpu::DeviceType::IntegratedGpu => "integrated_gpu",
        wgpu::DeviceType::VirtualGpu => "virtual_gpu",
        wgpu::DeviceType::Other => "other",
    }
    .to_string();
    AdapterDescription {
        name: info.name.clone(),
        backend,
        device_type,
        driver: format!("{} {}", info.driver, info.driver_info)
            .trim()
            .to_string(),
    }
}

/// Lists the adapters wgpu finds for GL and Vulkan (for `endotwin` diagnostics and tests).
pub fn list_adapters() -> Vec<AdapterDescription> {
    let _lifetime = gpu_access();
    let instance = make_instance(AdapterChoice::Auto);
    pollster::block_on(instance.enumerate_adapters(AdapterChoice::Auto.backends()))
        .iter()
        .map(|a| describe(&a.get_info()))
        .collect()
}

fn make_instance(choice: AdapterChoice) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = choice.backends();
    desc.flags = wgpu::InstanceFlags::empty();
    wgpu::Instance::new(desc)
}

fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let hw = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 1,
        wgpu::DeviceType::Cpu => 0,
    };
    // Tie-break: on a hardware GPU prefer Vulkan; on a software rasteriser prefer GL
    // (llvmpipe through GL measured slightly faster than lavapipe here).
    let vulkan = matches!(info.backend, wgpu::Backend::Vulkan);
    let backend = if hw > 0 {
        vulkan as u8
    } else {
        (!vulkan) as u8
    };
    (hw, backend)
}

/// The best adapter of `choice`'s backends (see [`rank`]; stable order otherwise, so the choice
/// is reproducible), with its description.
pub(super) fn pick(
    choice: AdapterChoice,
) -> Result<(wgpu::Adapter, AdapterDescription), RenderError> {
    let instance = make_instance(choice);
    let mut adapters = pollster::block_on(instance.enumerate_adapters(choice.backends()));
    let found: Vec<String> = adapters
        .iter()
        .map(|a| describe(&a.get_info()).to_string())
        .collect();
    tracing::debug!(?choice, adapters = ?found, "render: adapters found");
    // Best first; stable order otherwise, so the choice is reproducible.
    adapters.sort_by_key(|a| std::cmp::Reverse(rank(&a.get_info())));
    let Some(adapter) = adapters.into_iter().next() else {
        let wanted = format!("{choice:?}").to_ascii_lowercase();
        return Err(RenderError::NoAdapter {
            wanted,
            found: if found.is_empty() {
                "none".into()
            } else {
                found.join("; ")
            },
        });
    };
    let adapter_desc = describe(&adapter.get_info());
    tracing::info!(adapter = %adapter_desc, ?choice, "render: using adapter");
    Ok((adapter, adapter_desc))
}

/// The uncaptured wgpu errors of a device, in words, as they arrive.
pub(super) type ErrorLog = Arc<Mutex<Vec<String>>>;

/// The device and queue of `adapter` for a camera of `camera`'s size (refused past the adapter's
/// texture limit), with the log its uncaptured errors go to.
pub(super) fn open_device(
    adapter: &wgpu::Adapter,
    adapter_desc: &AdapterDescription,
    camera: &CameraConfig,
) -> Result<(wgpu::Device, wgpu::Queue, ErrorLog), RenderError> {
    let dev_err = |reason: String| RenderError::Device {
        adapter: adapter_desc.to_string(),
        reason,
    };
    let limits = adapter.limits();
    let side_limit = limits.max_texture_dimension_2d;
    if camera.width > side_limit || camera.height > side_limit {
        return Err(RenderError::BadCamera {
            field: "camera.width",
            reason: format!(
                "{}x{} exceeds the adapter's {side_limit} px texture limit",
                camera.width, camera.height
            ),
        });
    }
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("endotwin camera"),
        required_features: wgpu::Features::empty(),
        required_limits: limits,
        memory_hints: wgpu::MemoryHints::Performance,
        ..Default::default()
    }))
    .map_err(|e| dev_err(format!("request_device: {e}")))?;
    let errors = Arc::new(Mutex::new(Vec::new()));
    {
        let errors = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut v) = errors.lock() {
                v.push(e.to_string());
            }
        }));
    }
    Ok((device, queue, errors))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adapter_choice_parses_and_names_its_source() {
        assert_eq!(
            AdapterChoice::parse("GL", "camera.adapter").unwrap(),
            AdapterChoice::Gl
        );
        assert_eq!(
            AdapterChoice::parse("vulkan", "camera.adapter").unwrap(),
            AdapterChoice::Vulkan
        );
        assert_eq!(
            AdapterChoice::parse("", "camera.adapter").unwrap(),
            AdapterChoice::Auto
        );
        let e = AdapterChoice::parse("metal", ADAPTER_ENV)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ENDOTWIN_ADAPTER") && e.contains("metal"), "{e}");
    }
}
