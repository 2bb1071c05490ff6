//! Reading tensors back to the host with errors instead of silent empty vectors.

use anyhow::{Result, anyhow};
use burn::tensor::Tensor;

/// The values of `tensor` as f32 in row-major order; a failed device read or conversion is an
/// error naming `what` (never an empty vector that later code would misread as data).
pub fn to_host<const D: usize>(tensor: Tensor<D>, what: &str) -> Result<Vec<f32>> {
    let expected = tensor.shape().num_elements();
    let data = tensor
        .try_into_data()
        .map_err(|e| anyhow!("reading {what} from the device: {e:?}"))?;
    let values: Vec<f32> = data
        .convert::<f32>()
        .try_into_vec()
        .map_err(|e| anyhow!("reading {what}: {e:?}"))?;
    if values.len() != expected {
        return Err(anyhow!(
            "reading {what}: {} values for a tensor of {expected}",
            values.len()
        ));
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn values_come_back_in_row_major_order() {
        let device = crate::device::cpu_device();
        let t = Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0], [2, 2]),
            &device,
        );
        assert_eq!(
            to_host(t.transpose(), "x").unwrap(),
            vec![1.0, 3.0, 2.0, 4.0]
        );
    }
}
