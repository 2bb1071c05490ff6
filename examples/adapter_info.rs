//! Prints the wgpu adapter and whether it supports float atomic add (used by `.ci/run`).

fn main() {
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
}
