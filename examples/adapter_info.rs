//! Prints the wgpu adapter, whether it supports float atomic add, its fixed plane (subgroup)
//! size if any (which picks the `DirectPlanes` tile kernels on CPU adapters; used by `.ci/run`)
//! and its largest storage binding.

fn main() {
    // SAFETY: the first statement of `main`, before any thread exists.
    unsafe { prisplat::device::use_private_runtime_dir_if_unset() };
    let device = prisplat::device::wgpu_device();
    println!("adapter: {}", prisplat::device::adapter_name(&device));
    println!(
        "float atomic add: {}",
        if prisplat::device::float_atomic_add_supported(&device) {
            "supported (native path)"
        } else {
            "not supported (compare-and-swap path)"
        }
    );
    println!(
        "plane size: {}",
        match prisplat::device::fixed_plane_size(&device) {
            Some(lanes) => format!("{lanes} lanes, fixed"),
            None => "not fixed (the direct kernels read without plane operations)".into(),
        }
    );
    if let Some(bytes) = prisplat::device::max_binding_bytes(&device) {
        println!("largest storage binding: {} MiB", bytes >> 20);
    }
}
