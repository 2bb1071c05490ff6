//! Device selection and adapter facts (name, float atomics).

use burn::backend::DispatchDevice;
use burn::tensor::Device;
use cubecl::features::AtomicUsage;
use cubecl::prelude::*;

/// The default wgpu device (a real GPU when present, lavapipe on CPU-only machines). The
/// binaries call [`use_private_runtime_dir_if_unset`] first.
pub fn wgpu_device() -> Device {
    Device::wgpu(Default::default())
}

/// The device named `name`: `cpu` (burn's Flex CPU backend), `wgpu` (the default adapter,
/// [`wgpu_device`]), `wgpu:cpu` (the CPU Vulkan adapter, e.g. lavapipe, as a device of its
/// own), `wgpu:discrete:N`, `wgpu:integrated:N` or `wgpu:virtual:N` (the N-th such adapter).
/// Two names of one adapter (`wgpu` and `wgpu:cpu` under lavapipe) are two devices, each with
/// its own queue and memory. For configuration keys that list devices
/// (`training.devices` of a harmonizer preset).
pub fn named_device(name: &str) -> Result<Device, String> {
    use burn::tensor::DeviceKind;
    let indexed = |rest: &str| -> Result<usize, String> {
        rest.parse()
            .map_err(|_| format!("device `{name}`: `{rest}` is not an adapter index"))
    };
    let kind = match name.trim() {
        "cpu" => return Ok(cpu_device()),
        "wgpu" => DeviceKind::DefaultDevice,
        "wgpu:cpu" => DeviceKind::Cpu,
        other => match other
            .strip_prefix("wgpu:")
            .and_then(|rest| rest.split_once(':'))
        {
            Some(("discrete", n)) => DeviceKind::DiscreteGpu(indexed(n)?),
            Some(("integrated", n)) => DeviceKind::IntegratedGpu(indexed(n)?),
            Some(("virtual", n)) => DeviceKind::VirtualGpu(indexed(n)?),
            _ => {
                return Err(format!(
                    "unknown device `{name}` (known: cpu, wgpu, wgpu:cpu, wgpu:discrete:N, \
                     wgpu:integrated:N, wgpu:virtual:N)"
                ));
            }
        },
    };
    Ok(Device::wgpu(kind))
}

/// On a machine without a desktop session `XDG_RUNTIME_DIR` is unset, and Mesa's Vulkan
/// loader prints "error: XDG_RUNTIME_DIR is invalid or not set" several times at start-up,
/// which new users read as a failure. When it is unset (or not a directory), this points it at
/// a private folder (`$TMPDIR/prisplat-runtime-UID`, mode 0700). Returns the folder it set, if
/// any. The library never calls it: the binaries do, first thing in `main`.
///
/// # Safety
/// Writes the process environment: call it before any other thread exists (the first
/// statement of `main`), never from a library or a test thread.
pub unsafe fn use_private_runtime_dir_if_unset() -> Option<std::path::PathBuf> {
    let dir = private_runtime_dir()?;
    // SAFETY: the caller guarantees no other thread reads or writes the environment now.
    unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
    Some(dir)
}

/// The private folder [`use_private_runtime_dir_if_unset`] points `XDG_RUNTIME_DIR` at, created
/// (mode 0700), when the variable is unset or not a directory; `None` when it is usable.
fn private_runtime_dir() -> Option<std::path::PathBuf> {
    let current = std::env::var_os("XDG_RUNTIME_DIR");
    if current
        .as_ref()
        .is_some_and(|d| std::path::Path::new(d).is_dir())
    {
        return None;
    }
    #[cfg(unix)]
    let uid = std::fs::metadata("/proc/self").map_or(0, |m| {
        use std::os::unix::fs::MetadataExt;
        m.uid()
    });
    #[cfg(not(unix))]
    let uid = 0;
    let dir = std::env::temp_dir().join(format!("prisplat-runtime-{uid}"));
    std::fs::create_dir_all(&dir).ok()?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).ok()?;
    }
    Some(dir)
}

/// Adapter name as reported by the driver ("llvmpipe (LLVM …)" under lavapipe); for the CPU
/// tensor backend ([`cpu_device`]), "CPU tensor backend (Flex)".
pub fn adapter_name(device: &Device) -> String {
    if let Some(id) = device.identity() {
        return id.name.to_string();
    }
    let backend = match device.clone().inner().as_dispatch() {
        DispatchDevice::Flex(_) => "Flex",
        _ => "unknown",
    };
    format!("CPU tensor backend ({backend})")
}

/// Whether a CubeCL device supports `atomicAdd` on `f32` storage (checked at run time; the
/// kernels fall back to compare-and-swap when it does not). `false` off CubeCL devices.
pub fn float_atomic_add_supported(device: &Device) -> bool {
    match device.clone().inner().as_dispatch() {
        DispatchDevice::Cube(cube) => has_float_atomic_add(cube.client().properties()),
        _ => false,
    }
}

/// The one rule for native float atomics: the adapter's properties list `Add` among the uses
/// of atomic `f32` (the kernels' launches and [`float_atomic_add_supported`] both ask this).
pub fn has_float_atomic_add(properties: &cubecl_ir::DeviceProperties) -> bool {
    properties
        .atomic_type_usage(Type::atomic(f32::elem_type_native()))
        .contains(AtomicUsage::Add)
}

/// The plane (subgroup) size of `device`'s adapter when it is fixed (lavapipe: 8 lanes, one
/// AVX2 vector), else `None` (a range such as WARP's 4–128, or not a CubeCL device). CubeCL
/// 0.11 does not list plane operations among a CPU adapter's features, but the wgpu device is
/// created with every feature the adapter has, lavapipe's subgroup operations included, and
/// the plane sizes come from the adapter; the direct tile kernels use them
/// (`TileKernel::DirectPlanes`, docs/rasterizer.md).
pub fn fixed_plane_size(device: &Device) -> Option<u32> {
    match device.clone().inner().as_dispatch() {
        DispatchDevice::Cube(cube) => {
            let client = cube.client();
            let hardware = &client.properties().hardware;
            (hardware.plane_size_min == hardware.plane_size_max && hardware.plane_size_min > 0)
                .then_some(hardware.plane_size_min)
        }
        _ => None,
    }
}

/// The largest buffer one kernel binding of `device` may hold, bytes (CubeCL's page size: the
/// adapter's `max_storage_buffer_binding_size`, capped by its `max_buffer_size`), or `None`
/// off CubeCL devices. One tensor larger than this cannot be read by a kernel (e.g. a 1M-row
/// SH degree-3 rest band of 180 MB on lavapipe's 128 MiB).
pub fn max_binding_bytes(device: &Device) -> Option<u64> {
    match device.clone().inner().as_dispatch() {
        DispatchDevice::Cube(cube) => Some(cube.client().properties().memory.max_page_size),
        _ => None,
    }
}

/// The CPU tensor backend for the work that runs beside a CPU Vulkan driver (the mask
/// backbone, the harmonizer): burn's Flex (pure Rust, gemm + SIMD). Measured against the
/// deprecated NdArray in one alternating run (docs/generated/cpu_backends.md, 2026-12-16): 3.1× faster
/// on a harmonizer training step and 1.5× on a MobileNetV2 feature pass; NdArray is no longer
/// built. The tests' f64 oracle is this device configured to `F64` in its own test binary.
pub fn cpu_device() -> Device {
    Device::flex()
}

/// Whether `device` is a CPU implementation of Vulkan (Mesa lavapipe "llvmpipe", SwiftShader,
/// or any adapter without a physical card): there, some work is faster on the CPU tensor
/// backend and the direct tile kernels beat the shared-memory ones. The one adapter-kind rule
/// of the crate.
pub fn is_cpu_adapter(device: &Device) -> bool {
    let no_card = device.identity().is_some_and(|id| id.physical.is_none());
    let name = adapter_name(device).to_ascii_lowercase();
    no_card
        || ["llvmpipe", "lavapipe", "swiftshader"]
            .iter()
            .any(|cpu| name.contains(cpu))
}

/// Where the frozen networks beside a fit run — the mask backbone, LPIPS, the harmonizer:
/// the CPU tensor backend ([`cpu_device`]) when `train` is a CPU Vulkan driver (there,
/// convolutions are several times faster on Flex: docs/generated/cpu_backends.md; LPIPS(AlexNet) of one
/// 480×270 view took about 30 s on lavapipe, docs/history/notebook-2026-12.md#speed-of-a-fits-end), else
/// `train` itself.
pub fn auxiliary_device(train: &Device) -> Device {
    if is_cpu_adapter(train) {
        cpu_device()
    } else {
        train.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_tensor_backend_is_named_by_its_backend() {
        assert_eq!(adapter_name(&cpu_device()), "CPU tensor backend (Flex)");
        assert!(!is_cpu_adapter(&cpu_device()));
        assert!(!float_atomic_add_supported(&cpu_device()));
    }
}
