//! The Gaussian scene: a burn [`Module`] holding every optimised per-Gaussian parameter.

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};

/// Largest supported spherical-harmonics degree (3DGS uses 3: 16 coefficients per channel).
pub const MAX_SH_DEGREE: u32 = 3;

/// Number of SH coefficients per colour channel for a degree, `(d+1)²`.
pub const fn sh_coeff_count(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// 3D Gaussians in the 3DGS parameterisation.
///
/// - `means [N,3]` world positions
/// - `log_scales [N,3]` per-axis log standard deviation (scale = exp)
/// - `quats [N,4]` rotation (w, x, y, z), normalised on use (unnormalised and zero allowed)
/// - `sh_dc [N,1,3]` and `sh_rest [N,(d+1)²−1,3]` SH colour coefficients, the DC band and the
///   higher bands apart (colour = SH + 0.5, ≥ 0; `sh_rest` is `None` at degree 0)
/// - `opacity_logits [N]` opacity = sigmoid(logit)
///
/// DC and rest are separate parameters because every consumer wants them apart: the trainer
/// optimises them at different learning rates, the projection kernel reads them as two buffers
/// and the PLY stores `f_dc_*` and `f_rest_*`. A packed `[N,K,3]` parameter would be narrowed
/// in every forward pass and its gradient assembled from the two parts in every backward pass.
#[derive(Module, Debug)]
pub struct Gaussians {
    /// `[N,3]` world-space centres.
    pub means: Param<Tensor<2>>,
    /// `[N,3]` log of the per-axis standard deviations.
    pub log_scales: Param<Tensor<2>>,
    /// `[N,4]` rotations as (w, x, y, z) quaternions.
    pub quats: Param<Tensor<2>>,
    /// `[N,1,3]` spherical-harmonics DC band.
    pub sh_dc: Param<Tensor<3>>,
    /// `[N,(d+1)²−1,3]` spherical-harmonics bands 1..d; `None` at degree 0.
    pub sh_rest: Option<Param<Tensor<3>>>,
    /// `[N]` opacity logits.
    pub opacity_logits: Param<Tensor<1>>,
}

/// Why host-side Gaussian data was rejected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GaussiansError {
    /// A tensor has the wrong shape.
    #[error("`{name}` has shape {actual:?}, expected {expected}")]
    Shape {
        /// Tensor name.
        name: &'static str,
        /// Shape found.
        actual: Vec<usize>,
        /// Description of the expected shape.
        expected: String,
    },
    /// A value is NaN or infinite.
    #[error("`{name}` holds a non-finite value ({value}) at flat index {index}")]
    NonFinite {
        /// Tensor name.
        name: &'static str,
        /// Flat element index.
        index: usize,
        /// The value.
        value: f32,
    },
}

/// Host copy of Gaussian parameters (row-major), the exchange format of files and tests.
#[derive(Clone, Debug, PartialEq)]
pub struct GaussianData {
    /// `[N*3]`.
    pub means: Vec<f32>,
    /// `[N*3]`.
    pub log_scales: Vec<f32>,
    /// `[N*4]`.
    pub quats: Vec<f32>,
    /// `[N*K*3]`, K = (d+1)².
    pub sh_coeffs: Vec<f32>,
    /// `[N]`.
    pub opacity_logits: Vec<f32>,
    /// SH degree d.
    pub sh_degree: u32,
}

impl GaussianData {
    /// No Gaussians yet, every buffer with room for `n` of SH degree `sh_degree`: the start of
    /// the loaders and generators that push Gaussian by Gaussian.
    pub fn with_capacity(n: usize, sh_degree: u32) -> Self {
        Self {
            means: Vec::with_capacity(n * 3),
            log_scales: Vec::with_capacity(n * 3),
            quats: Vec::with_capacity(n * 4),
            sh_coeffs: Vec::with_capacity(n * sh_coeff_count(sh_degree) * 3),
            opacity_logits: Vec::with_capacity(n),
            sh_degree,
        }
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.opacity_logits.len()
    }

    /// True when there are no Gaussians.
    pub fn is_empty(&self) -> bool {
        self.opacity_logits.is_empty()
    }

    /// Checks lengths against N and the SH degree, and that every value is finite.
    pub fn validate(&self) -> Result<(), GaussiansError> {
        let n = self.len();
        let k = sh_coeff_count(self.sh_degree);
        let checks: [(&'static str, &Vec<f32>, usize, String); 4] = [
            ("means", &self.means, n * 3, format!("[{n}, 3]")),
            ("log_scales", &self.log_scales, n * 3, format!("[{n}, 3]")),
            ("quats", &self.quats, n * 4, format!("[{n}, 4]")),
            (
                "sh_coeffs",
                &self.sh_coeffs,
                n * k * 3,
                format!("[{n}, {k}, 3]"),
            ),
        ];
        if self.sh_degree > MAX_SH_DEGREE {
            return Err(GaussiansError::Shape {
                name: "sh_coeffs",
                actual: vec![n, k, 3],
                expected: format!("SH degree ≤ {MAX_SH_DEGREE}"),
            });
        }
        for (name, values, len, expected) in checks {
            if values.len() != len {
                return Err(GaussiansError::Shape {
                    name,
                    actual: vec![values.len()],
                    expected,
                });
            }
        }
        for (name, values) in [
            ("means", &self.means),
            ("log_scales", &self.log_scales),
            ("quats", &self.quats),
            ("sh_coeffs", &self.sh_coeffs),
            ("opacity_logits", &self.opacity_logits),
        ] {
            if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(GaussiansError::NonFinite { name, index, value });
            }
        }
        Ok(())
    }
}

/// A float tensor from host `f32` values in the device's default float dtype (f64 on a CPU
/// device configured for f64), so host data never silently pins a computation to f32.
pub fn float_tensor<const D: usize>(
    values: Vec<f32>,
    shape: [usize; D],
    device: &Device,
) -> Tensor<D> {
    Tensor::<D>::from_data(TensorData::new(values, shape), device)
        .cast(device.settings().float_dtype)
}

impl Gaussians {
    /// Uploads host data (not validated: see [`GaussianData::validate`]; the renderer masks out
    /// Gaussians with non-finite parameters).
    pub fn from_data(data: &GaussianData, device: &Device) -> Self {
        let n = data.len();
        let k = sh_coeff_count(data.sh_degree);
        let t2 = |v: &Vec<f32>, c: usize| float_tensor::<2>(v.clone(), [n, c], device);
        let (dc, rest) = split_sh(&data.sh_coeffs, k);
        Self {
            means: Param::from_tensor(t2(&data.means, 3)),
            log_scales: Param::from_tensor(t2(&data.log_scales, 3)),
            quats: Param::from_tensor(t2(&data.quats, 4)),
            sh_dc: Param::from_tensor(float_tensor(dc, [n, 1, 3], device)),
            sh_rest: (k > 1).then(|| Param::from_tensor(float_tensor(rest, [n, k - 1, 3], device))),
            opacity_logits: Param::from_tensor(float_tensor(
                data.opacity_logits.clone(),
                [n],
                device,
            )),
        }
    }

    /// Downloads the parameters to the host.
    pub fn to_data(&self) -> GaussianData {
        // A failed read-back is a bug, never an empty scene to write out.
        let read = |d: burn::tensor::TensorData| {
            d.convert::<f32>()
                .try_into_vec::<f32>()
                .expect("Gaussian parameters read back as f32")
        };
        GaussianData {
            means: read(self.means.val().into_data()),
            log_scales: read(self.log_scales.val().into_data()),
            quats: read(self.quats.val().into_data()),
            sh_coeffs: join_sh(
                &read(self.sh_dc.val().into_data()),
                &self
                    .sh_rest
                    .as_ref()
                    .map_or_else(Vec::new, |rest| read(rest.val().into_data())),
                self.num_gaussians(),
            ),
            opacity_logits: read(self.opacity_logits.val().into_data()),
            sh_degree: self.sh_degree(),
        }
    }

    /// Number of Gaussians N.
    pub fn num_gaussians(&self) -> usize {
        self.means.dims()[0]
    }

    /// SH coefficients stored per channel, K = (d+1)².
    pub fn sh_coeff_count(&self) -> usize {
        1 + self.sh_rest.as_ref().map_or(0, |rest| rest.dims()[1])
    }

    /// SH degree stored (`sqrt(K) - 1`).
    pub fn sh_degree(&self) -> u32 {
        ((self.sh_coeff_count() as f64).sqrt().round() as u32).saturating_sub(1)
    }

    /// `[N,K,3]` all SH coefficients, DC first (a concatenation: for the reference rasterizer
    /// and for tools that want the packed layout).
    pub fn sh_coeffs(&self) -> Tensor<3> {
        match &self.sh_rest {
            Some(rest) => Tensor::cat(vec![self.sh_dc.val(), rest.val()], 1),
            None => self.sh_dc.val(),
        }
    }

    /// `[N,K,3]` gradient of the SH coefficients in the packed layout of [`Self::sh_coeffs`]
    /// (DC and rest gradients joined), `None` when the DC band has none.
    pub fn sh_coeffs_grad(&self, grads: &burn::tensor::Gradients) -> Option<Tensor<3>> {
        let dc = self.sh_dc.grad(grads)?;
        match &self.sh_rest {
            Some(rest) => {
                let rest = rest.grad(grads)?;
                Some(Tensor::cat(vec![dc, rest], 1))
            }
            None => Some(dc),
        }
    }
}

/// Splits host SH coefficients `[N*K*3]` (DC first per Gaussian) into the DC band `[N*3]` and
/// the rest `[N*(K−1)*3]`.
fn split_sh(packed: &[f32], k: usize) -> (Vec<f32>, Vec<f32>) {
    let row = k * 3;
    let n = packed.len().checked_div(row).unwrap_or(0);
    let mut dc = Vec::with_capacity(n * 3);
    let mut rest = Vec::with_capacity(n * (row - 3));
    for coeffs in packed.chunks_exact(row) {
        dc.extend_from_slice(&coeffs[..3]);
        rest.extend_from_slice(&coeffs[3..]);
    }
    (dc, rest)
}

/// Joins host DC `[N*3]` and rest `[N*(K−1)*3]` coefficients into the packed `[N*K*3]` layout.
fn join_sh(dc: &[f32], rest: &[f32], n: usize) -> Vec<f32> {
    let rest_row = rest.len().checked_div(n).unwrap_or(0);
    let mut packed = Vec::with_capacity(dc.len() + rest.len());
    for i in 0..n {
        packed.extend_from_slice(&dc[i * 3..i * 3 + 3]);
        packed.extend_from_slice(&rest[i * rest_row..(i + 1) * rest_row]);
    }
    packed
}

/// The Gaussian parameters as separate tensors, with the SH split into the DC band and the
/// higher bands: what the projection kernel reads. The trainer optimises DC and rest at
/// different learning rates, so handing them over separately avoids a concatenation in every
/// forward pass, a split of its gradient in every backward pass and a strided gradient in the
/// optimiser (together ~1 s of a 3 s step at 100k Gaussians on lavapipe;
/// docs/generated/training_benchmark.md). Shapes as in [`Gaussians`]; `sh_dc [N,1,3]`,
/// `sh_rest [N,(d+1)²−1,3]` (`None` at degree 0).
#[derive(Clone, Debug)]
pub struct GaussianTensors {
    /// `[N,3]` world-space centres.
    pub means: Tensor<2>,
    /// `[N,3]` log standard deviations.
    pub log_scales: Tensor<2>,
    /// `[N,4]` quaternions (w, x, y, z).
    pub quats: Tensor<2>,
    /// `[N,1,3]` SH DC band.
    pub sh_dc: Tensor<3>,
    /// `[N,K−1,3]` SH bands 1.. (`None` at SH degree 0).
    pub sh_rest: Option<Tensor<3>>,
    /// `[N]` opacity logits.
    pub opacity_logits: Tensor<1>,
}

/// A parameter holding `tensor` unchanged. `Param::from_tensor` would call `require_grad`,
/// which panics on tensors that are not autodiff leaves (e.g. a selection of leaves).
fn wrap<const D: usize>(tensor: &Tensor<D>) -> Param<Tensor<D>> {
    Param::initialized(burn::module::ParamId::new(), tensor.clone())
}

impl GaussianTensors {
    /// The tensors of a module (its parameters' values; gradients flow to the parameters).
    pub fn from_module(gaussians: &Gaussians) -> Self {
        Self {
            means: gaussians.means.val(),
            log_scales: gaussians.log_scales.val(),
            quats: gaussians.quats.val(),
            sh_dc: gaussians.sh_dc.val(),
            sh_rest: gaussians.sh_rest.as_ref().map(Param::val),
            opacity_logits: gaussians.opacity_logits.val(),
        }
    }

    /// A module holding these tensors as they are (gradients flow back to them).
    pub fn to_module(&self) -> Gaussians {
        Gaussians {
            means: wrap(&self.means),
            log_scales: wrap(&self.log_scales),
            quats: wrap(&self.quats),
            sh_dc: wrap(&self.sh_dc),
            sh_rest: self.sh_rest.as_ref().map(wrap),
            opacity_logits: wrap(&self.opacity_logits),
        }
    }

    /// `[N,K,3]` all SH coefficients (a concatenation).
    pub fn sh_coeffs(&self) -> Tensor<3> {
        match &self.sh_rest {
            Some(rest) => Tensor::cat(vec![self.sh_dc.clone(), rest.clone()], 1),
            None => self.sh_dc.clone(),
        }
    }

    /// Number of Gaussians N.
    pub fn num_gaussians(&self) -> usize {
        self.means.dims()[0]
    }

    /// SH coefficients stored per channel, K = (d+1)².
    pub fn sh_coeff_count(&self) -> usize {
        1 + self.sh_rest.as_ref().map_or(0, |rest| rest.dims()[1])
    }

    /// SH degree stored (`sqrt(K) − 1`).
    pub fn sh_degree(&self) -> u32 {
        ((self.sh_coeff_count() as f64).sqrt().round() as u32).saturating_sub(1)
    }

    /// The device of the tensors.
    pub fn device(&self) -> Device {
        self.means.device()
    }

    /// The Gaussians at `rows` (`[M]` indices into the N rows), in that order.
    pub fn select_rows(&self, rows: &Tensor<1, burn::tensor::Int>) -> Self {
        Self {
            means: self.means.clone().select(0, rows.clone()),
            log_scales: self.log_scales.clone().select(0, rows.clone()),
            quats: self.quats.clone().select(0, rows.clone()),
            sh_dc: self.sh_dc.clone().select(0, rows.clone()),
            sh_rest: self.sh_rest.clone().map(|r| r.select(0, rows.clone())),
            opacity_logits: self.opacity_logits.clone().select(0, rows.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Host Gaussians of degree `degree` whose every value is distinct, so a swapped or shifted
    /// coefficient cannot go unnoticed.
    fn distinct(n: usize, degree: u32) -> GaussianData {
        let k = sh_coeff_count(degree);
        let seq = |len: usize, start: f32| (0..len).map(|i| start + i as f32).collect();
        GaussianData {
            means: seq(n * 3, 0.0),
            log_scales: seq(n * 3, 100.0),
            quats: seq(n * 4, 200.0),
            sh_coeffs: seq(n * k * 3, 300.0),
            opacity_logits: seq(n, 400.0),
            sh_degree: degree,
        }
    }

    #[test]
    fn the_module_round_trips_host_data_at_every_sh_degree() {
        let device = crate::device::cpu_device();
        for degree in 0..=MAX_SH_DEGREE {
            let data = distinct(5, degree);
            let module = Gaussians::from_data(&data, &device);
            assert_eq!(module.sh_degree(), degree);
            assert_eq!(module.sh_dc.dims(), [5, 1, 3]);
            assert_eq!(module.sh_rest.is_some(), degree > 0);
            assert_eq!(module.to_data(), data, "degree {degree}");
            // The packed view keeps the host layout: DC first per Gaussian.
            let packed: Vec<f32> = module
                .sh_coeffs()
                .into_data()
                .convert::<f32>()
                .try_to_vec()
                .unwrap();
            assert_eq!(packed, data.sh_coeffs, "degree {degree}");
        }
    }

    #[test]
    fn tensors_and_module_convert_without_changing_a_value() {
        let device = crate::device::cpu_device();
        let data = distinct(4, 2);
        let module =
            GaussianTensors::from_module(&Gaussians::from_data(&data, &device)).to_module();
        assert_eq!(module.to_data(), data);
    }
}
