//! [`RowOrderBackend`] for burn's CubeCL backend: keys from the values, then the stable radix
//! sort of the rasterizer's binning.

use super::RowOrderBackend;
use crate::render::splat::cube::{Alloc, elementwise, radix_sort, scan_exclusive};
use burn::backend::TensorMetadata;
use burn_cubecl::CubeBackend;
use burn_cubecl::kernel::into_contiguous;
use burn_cubecl::tensor::CubeTensor;
use prisplat_kernels::order::{descending_keys, nonzero_flags};

impl RowOrderBackend for CubeBackend {
    fn order_descending(values: CubeTensor) -> CubeTensor {
        let values = into_contiguous(values);
        let n = values.shape()[0];
        let alloc = Alloc { like: &values };
        let keys = alloc.u32s(n);
        let ids = alloc.u32s(n);
        let (count, dim) = elementwise(&values.client, n);
        descending_keys::launch(
            &values.client,
            count,
            dim,
            values.clone().into_buffer_arg(),
            keys.clone().into_buffer_arg(),
            ids.clone().into_buffer_arg(),
            n as u32,
        );
        radix_sort(&alloc, keys, ids, n, 32).1
    }

    fn count_nonzero(values: CubeTensor) -> CubeTensor {
        let values = into_contiguous(values);
        let n = values.shape()[0];
        let alloc = Alloc { like: &values };
        let flags = alloc.u32s(n);
        let (count, dim) = elementwise(&values.client, n);
        nonzero_flags::launch(
            &values.client,
            count,
            dim,
            values.clone().into_buffer_arg(),
            flags.clone().into_buffer_arg(),
            n as u32,
        );
        scan_exclusive(&alloc, &flags, n).1
    }
}
