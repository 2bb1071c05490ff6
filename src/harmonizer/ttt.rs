//! The large-chunk test-time-training layer of LaCT with SwiGLU fast weights (docs/method.md §4.3).
//!
//! One update over the whole chunk of context tokens: the fast weights W0, W2 `[h, r·h]` and
//! W1 `[r·h, h]` start at slow (learned) values, take one step
//! `W ← W + NS5(ΔW)` from the dot-product TTT loss with per-token learning rates η and
//! per-token weights β, are weight-normalised per output column back to the initial norms, and
//! are then applied to every token (context and query): `o = (SiLU(q·W0) ⊙ (q·W2))·W1`.
//! Everything is differentiable (the slow weights, qkv projection and lr head learn through it).

use burn::module::{Module, Param};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Tensor};

/// Newton–Schulz quintic coefficients (a, b, c) of Muon (5-step variant, docs/method.md §4.3).
pub const NEWTON_SCHULZ_COEFFICIENTS: (f64, f64, f64) = (3.4445, -4.7750, 2.0315);
/// Regulariser of the Frobenius norm in Newton–Schulz (`√(Σg² + ε²)`).
const NEWTON_SCHULZ_EPS: f64 = 1e-7;
/// Regulariser of the q/k norms (`√(Σx² + ε²)`).
const QK_NORM_EPS: f64 = 1e-5;
/// Regulariser of the column norms in the weight normalisation (`√(Σw² + ε²)`).
const WEIGHT_NORM_EPS: f64 = 1e-5;
/// Epsilon of the output RMSNorm.
const RMS_EPS: f64 = 1e-5;

/// Lower clamp of the logistic's argument: `e^{80}` is finite in f32 (≈ 5.5e34), while below
/// ≈ −88 `e^{−x}` overflows and the gradient `e^{−x}/(1+e^{−x})²` becomes inf/inf = NaN.
const SIGMOID_MIN_ARGUMENT: f64 = -80.0;

/// Logistic function `1 / (1 + e^{−x})` in the tensor's own precision (burn 0.22's `sigmoid`
/// evaluates f64 tensors at about f32 precision, which the f64 finite-difference test of this
/// layer exposes). The argument is clamped at [`SIGMOID_MIN_ARGUMENT`], so values and
/// gradients stay finite for any x (below the clamp the value is ≈ 1.8e-35, the gradient 0).
pub fn sigmoid<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.clamp_min(SIGMOID_MIN_ARGUMENT)
        .neg()
        .exp()
        .add_scalar(1.0)
        .recip()
}

/// `x · σ(x)` with [`sigmoid`].
pub fn silu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.clone() * sigmoid(x)
}

/// Muon's orthogonalisation: `steps` Newton–Schulz iterations on `g` `[m, n]` (transposed
/// internally when m > n), after Frobenius normalisation. The result has singular values near 1
/// (in ≈ [0.7, 1.2] for 5 steps), whatever the scale of `g`.
pub fn newton_schulz(g: Tensor<2>, steps: usize) -> Tensor<2> {
    let [m, n] = g.dims();
    let transposed = m > n;
    let g = if transposed { g.transpose() } else { g };
    // ε inside the root: the gradient of √(Σg²) at g = 0 is inf·0 = NaN, of √(Σg² + ε²) zero.
    let norm = g
        .clone()
        .powi_scalar(2)
        .sum()
        .add_scalar(NEWTON_SCHULZ_EPS * NEWTON_SCHULZ_EPS)
        .sqrt();
    let mut x = g / norm.unsqueeze_dim::<2>(0);
    let (a, b, c) = NEWTON_SCHULZ_COEFFICIENTS;
    for _ in 0..steps {
        let gram = x.clone().matmul(x.clone().transpose());
        let poly = gram.clone().mul_scalar(b) + gram.clone().matmul(gram).mul_scalar(c);
        x = x.clone().mul_scalar(a) + poly.matmul(x);
    }
    if transposed { x.transpose() } else { x }
}

/// Scales each column of `w` (norm over rows, the input axis) to the norm of the same column of
/// `reference` (treated as a constant).
fn weight_norm(w: Tensor<2>, reference: Tensor<2>) -> Tensor<2> {
    let target = reference.detach().powi_scalar(2).sum_dim(0).sqrt();
    let current = w
        .clone()
        .powi_scalar(2)
        .sum_dim(0)
        .add_scalar(WEIGHT_NORM_EPS * WEIGHT_NORM_EPS)
        .sqrt();
    w * target / current
}

/// `x / ‖x‖` along the last axis.
fn unit_rows(x: Tensor<2>) -> Tensor<2> {
    let norm = x
        .clone()
        .powi_scalar(2)
        .sum_dim(1)
        .add_scalar(QK_NORM_EPS * QK_NORM_EPS)
        .sqrt();
    x / norm
}

/// The fast weights of one update.
#[derive(Clone, Debug)]
pub struct FastWeights {
    /// `[h, r·h]` gate input weights.
    pub w0: Tensor<2>,
    /// `[r·h, h]` output weights.
    pub w1: Tensor<2>,
    /// `[h, r·h]` value input weights.
    pub w2: Tensor<2>,
}

impl FastWeights {
    /// `f_W(x) = (SiLU(x·W0) ⊙ (x·W2))·W1` for `x` `[N, h]`.
    pub fn apply(&self, x: Tensor<2>) -> Tensor<2> {
        (silu(x.clone().matmul(self.w0.clone())) * x.matmul(self.w2.clone()))
            .matmul(self.w1.clone())
    }
}

/// Per-token inputs of one fast-weight update (all `[C, ·]` over the C context tokens).
pub struct UpdateInputs {
    /// Unit keys `[C, h]`.
    pub keys: Tensor<2>,
    /// Values `[C, h]`.
    pub values: Tensor<2>,
    /// Learning rates `[C, 3]` for (W0, W1, W2).
    pub learning_rates: Tensor<2>,
    /// Token weights β `[C, 1]` (σ(⟨q,k⟩) in the mask-aware update, 1 in plain LaCT, 0 for a
    /// token that must not write).
    pub token_weights: Tensor<2>,
}

/// One large-chunk update of `initial` from `inputs` (docs/method.md §4.3), `steps` Newton–Schulz
/// iterations, then weight normalisation to the initial column norms.
pub fn fast_weight_update(
    initial: &FastWeights,
    inputs: &UpdateInputs,
    steps: usize,
) -> FastWeights {
    let k = inputs.keys.clone();
    let v = inputs.values.clone();
    let lr = inputs.learning_rates.clone() * inputs.token_weights.clone();
    let lr0 = lr.clone().narrow(1, 0, 1);
    let lr1 = lr.clone().narrow(1, 1, 1);
    let lr2 = lr.narrow(1, 2, 1);
    let gate = k.clone().matmul(initial.w0.clone()); // [C, rh]
    let up = k.clone().matmul(initial.w2.clone()); // [C, rh]
    let gate_sigmoid = sigmoid(gate.clone());
    let gate_silu = gate.clone() * gate_sigmoid.clone();
    let hidden = gate_silu.clone() * up.clone();
    let err = v.clone().matmul(initial.w1.clone().transpose()); // [C, rh]
    let d_w1 = (hidden * lr1).transpose().matmul(v); // [rh, h]
    let d_w2 = k.clone().transpose().matmul(err.clone() * gate_silu * lr2); // [h, rh]
    let silu_grad =
        gate_sigmoid.clone() * (gate * gate_sigmoid.neg().add_scalar(1.0)).add_scalar(1.0);
    let d_w0 = k.transpose().matmul(err * up * silu_grad * lr0); // [h, rh]
    let step = |w: &Tensor<2>, delta: Tensor<2>| {
        weight_norm(w.clone() + newton_schulz(delta, steps), w.clone())
    };
    FastWeights {
        w0: step(&initial.w0, d_w0),
        w1: step(&initial.w1, d_w1),
        w2: step(&initial.w2, d_w2),
    }
}

/// The TTT layer as a burn Module (one head: h = d).
#[derive(Module, Debug)]
pub struct TttLayer {
    /// `Linear(d, 3d)` producing q, k, v (then SiLU).
    pub to_qkv: Linear,
    /// `Linear(d, 3)` token learning-rate head (with bias).
    pub lr_head: Linear,
    /// Initial W0 `[d, r·d]`.
    pub w0: Param<Tensor<2>>,
    /// Initial W1 `[r·d, d]`.
    pub w1: Param<Tensor<2>>,
    /// Initial W2 `[d, r·d]`.
    pub w2: Param<Tensor<2>>,
    /// Output RMSNorm gain `[d]`.
    pub out_norm: Param<Tensor<1>>,
    /// Output projection `Linear(d, d)`.
    pub out_proj: Linear,
    /// softplus⁻¹ of the base learning rate.
    lr_offset: f64,
    /// Newton–Schulz iterations.
    muon_steps: usize,
}

/// How a TTT forward pass weighs context tokens.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TokenWeighting {
    /// β = σ(⟨q,k⟩) (PriSplat's mask-aware update).
    MaskAware,
    /// β = 1 (plain LaCT).
    Plain,
}

impl TttLayer {
    /// A layer of width `dim`, fast hidden `hidden`, with LaCT's init (projections N(0, 0.02),
    /// output projection N(0, `out_std`), fast weights N(0, 2/fan_in)).
    pub fn new(
        dim: usize,
        hidden: usize,
        base_lr: f64,
        muon_steps: usize,
        out_std: f64,
        device: &Device,
    ) -> Self {
        let normal = |std: f64| Initializer::Normal { mean: 0.0, std };
        let w = |rows: usize, cols: usize, fan_in: usize| {
            Param::from_tensor(Tensor::random(
                [rows, cols],
                burn::tensor::Distribution::Normal(0.0, (2.0 / fan_in as f64).sqrt()),
                device,
            ))
        };
        Self {
            to_qkv: LinearConfig::new(dim, 3 * dim)
                .with_bias(false)
                .with_initializer(normal(0.02))
                .init(device),
            lr_head: LinearConfig::new(dim, 3)
                .with_initializer(normal(0.02))
                .init(device),
            w0: w(dim, hidden, dim),
            w1: w(hidden, dim, hidden),
            w2: w(dim, hidden, dim),
            out_norm: Param::from_tensor(Tensor::ones([dim], device)),
            out_proj: LinearConfig::new(dim, dim)
                .with_bias(false)
                .with_initializer(normal(out_std))
                .init(device),
            lr_offset: (base_lr.exp_m1()).ln(),
            muon_steps,
        }
    }

    /// `x` `[N, d]` (context tokens first, `context` of them) → `[N, d]`. `token_prior`
    /// `[context, 1]` (in [0, 1]), when given, multiplies every context token's β: the
    /// geometry-conditioned harmonizer passes each token's evidence coverage, so that tokens
    /// without a valid warp or a visible target pixel write less (a documented deviation,
    /// docs/harmonizer.md).
    pub fn forward(
        &self,
        x: Tensor<2>,
        context: usize,
        weighting: TokenWeighting,
        token_prior: Option<Tensor<2>>,
    ) -> Tensor<2> {
        let dim = x.dims()[1];
        let qkv = silu(self.to_qkv.forward(x.clone()));
        let q = unit_rows(qkv.clone().narrow(1, 0, dim));
        let k = unit_rows(qkv.clone().narrow(1, dim, dim));
        let v = qkv.narrow(1, 2 * dim, dim);
        let lr = softplus(self.lr_head.forward(x).add_scalar(self.lr_offset), 1.0);
        let (qc, kc) = (
            q.clone().narrow(0, 0, context),
            k.clone().narrow(0, 0, context),
        );
        let token_weights = match weighting {
            TokenWeighting::MaskAware => sigmoid((qc * kc.clone()).sum_dim(1)),
            TokenWeighting::Plain => Tensor::ones([context, 1], &k.device()),
        };
        let token_weights = match token_prior {
            Some(prior) => token_weights * prior,
            None => token_weights,
        };
        let inputs = UpdateInputs {
            keys: kc,
            values: v.narrow(0, 0, context),
            learning_rates: lr.narrow(0, 0, context),
            token_weights,
        };
        let fast = fast_weight_update(&self.initial(), &inputs, self.muon_steps);
        let out = fast.apply(q);
        let rms = out
            .clone()
            .powi_scalar(2)
            .mean_dim(1)
            .add_scalar(RMS_EPS)
            .sqrt();
        let out = out / rms * self.out_norm.val().unsqueeze_dim::<2>(0);
        self.out_proj.forward(out)
    }

    /// The slow initial fast weights.
    pub fn initial(&self) -> FastWeights {
        FastWeights {
            w0: self.w0.val(),
            w1: self.w1.val(),
            w2: self.w2.val(),
        }
    }
}
