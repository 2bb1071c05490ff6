//! `SsimBackend` for burn's CubeCL backend: allocation and the four kernel launches.

use super::{SsimBackend, SsimShape};
use burn::backend::TensorMetadata;
use burn::tensor::{DType, Shape};
use burn_cubecl::CubeBackend;
use burn_cubecl::kernel::into_contiguous;
use burn_cubecl::ops::numeric::empty_device_contiguous_dtype;
use burn_cubecl::tensor::CubeTensor;
use cubecl::prelude::*;
use prisplat_kernels::constants::WORKGROUP;
use prisplat_kernels::ssim::{
    run_threads, ssim_columns, ssim_grad_columns, ssim_grad_rows, ssim_rows,
};

fn empty(like: &CubeTensor, len: usize) -> CubeTensor {
    empty_device_contiguous_dtype(
        like.client.clone(),
        like.device.clone(),
        Shape::new([len.max(1)]),
        DType::F32,
    )
}

fn launch_dims(like: &CubeTensor, threads: u32) -> (CubeCount, CubeDim) {
    let dim = CubeDim::new_1d(WORKGROUP);
    (
        cubecl::calculate_cube_count_elemwise(&like.client, (threads as usize).max(1), dim),
        dim,
    )
}

/// Launch shapes of the row passes and the column passes for `shape` and runs of `run`.
fn pass_dims(like: &CubeTensor, shape: &SsimShape, run: u32) -> [(CubeCount, CubeDim); 2] {
    let (w, h, c) = (shape.width, shape.height, shape.channels);
    [
        launch_dims(like, run_threads(h, w, c, run)),
        launch_dims(like, run_threads(1, h, w * c, run)),
    ]
}

impl SsimBackend for CubeBackend {
    fn ssim_forward(
        a: CubeTensor,
        b: CubeTensor,
        window: CubeTensor,
        shape: SsimShape,
    ) -> CubeTensor {
        let a = into_contiguous(a);
        let b = into_contiguous(b);
        let window = into_contiguous(window);
        let n = shape.len();
        assert_eq!(
            a.shape().num_elements(),
            n,
            "ssim: image does not match its shape"
        );
        let rows = empty(&a, 5 * n);
        let out = empty(&a, 4 * n);
        let run = shape.run;
        let [(row_count, row_dim), (column_count, column_dim)] = pass_dims(&a, &shape, run);
        ssim_rows::launch(
            &a.client,
            row_count,
            row_dim,
            a.clone().into_buffer_arg(),
            b.into_buffer_arg(),
            window.clone().into_buffer_arg(),
            rows.clone().into_buffer_arg(),
            shape.width,
            shape.channels,
            n as u32,
            run,
        );
        ssim_columns::launch(
            &a.client,
            column_count,
            column_dim,
            rows.into_buffer_arg(),
            window.into_buffer_arg(),
            out.clone().into_buffer_arg(),
            shape.width,
            shape.height,
            shape.channels,
            n as u32,
            run,
        );
        out
    }

    fn ssim_backward(
        a: CubeTensor,
        b: CubeTensor,
        window: CubeTensor,
        packed: CubeTensor,
        v_packed: CubeTensor,
        shape: SsimShape,
    ) -> CubeTensor {
        let a = into_contiguous(a);
        let b = into_contiguous(b);
        let window = into_contiguous(window);
        let packed = into_contiguous(packed);
        let v_packed = into_contiguous(v_packed);
        let n = shape.len();
        let rows = empty(&a, 3 * n);
        let v_a = empty(&a, n);
        let run = shape.run;
        let [(row_count, row_dim), (column_count, column_dim)] = pass_dims(&a, &shape, run);
        ssim_grad_rows::launch(
            &a.client,
            row_count,
            row_dim,
            packed.into_buffer_arg(),
            v_packed.into_buffer_arg(),
            window.clone().into_buffer_arg(),
            rows.clone().into_buffer_arg(),
            shape.width,
            shape.channels,
            n as u32,
            run,
        );
        ssim_grad_columns::launch(
            &a.client,
            column_count,
            column_dim,
            a.clone().into_buffer_arg(),
            b.into_buffer_arg(),
            rows.into_buffer_arg(),
            window.into_buffer_arg(),
            v_a.clone().into_buffer_arg(),
            shape.width,
            shape.height,
            shape.channels,
            n as u32,
            run,
        );
        v_a
    }
}
