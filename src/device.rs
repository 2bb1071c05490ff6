//! Device selection and adapter facts (name, float atomics).

use burn::backend::DispatchDevice;
use burn::tensor::Device;
use cubecl::features::AtomicUsage;
use cubecl::prelude::*;

/// The default wgpu device (a real GPU when present, lavapipe on CPU-only machines).
pub fn wgpu_device() -> Device {
    Device::wgpu(Default::default())
}

/// Adapter name as reported by the driver ("llvmpipe (LLVM …)" under lavapipe).
pub fn adapter_name(device: &Device) -> String {
    device
        .identity()
        .map(|id| id.name.to_string())
        .unwrap_or_else(|| "CPU tensor backend (NdArray)".to_string())
}

/// Whether a CubeCL device supports `atomicAdd` on `f32` storage (checked at run time; the
/// kernels fall back to compare-and-swap when it does not). `false` off CubeCL devices.
pub fn float_atomic_add_supported(device: &Device) -> bool {
    match device.clone().inner().as_dispatch() {
        DispatchDevice::Cube(cube) => cube
            .client()
            .properties()
            .atomic_type_usage(Type::atomic(f32::elem_type_native()))
            .contains(AtomicUsage::Add),
        _ => false,
    }
}

/// Whether `device` is a CPU implementation of Vulkan (Mesa lavapipe "llvmpipe", SwiftShader):
/// there, some work is faster on the CPU tensor backend.
pub fn is_cpu_adapter(device: &Device) -> bool {
    let name = adapter_name(device).to_ascii_lowercase();
    ["llvmpipe", "lavapipe", "swiftshader"]
        .iter()
        .any(|cpu| name.contains(cpu))
}
