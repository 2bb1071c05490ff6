//! One optimised tensor with its own Adam moments (`ParamTensor`): the building block of the
//! Gaussian parameters ([`crate::train::params`]) and the mask MLP ([`crate::mask`]). It lives
//! below both so that the mask module does not depend on the trainer. Rows can be selected and
//! appended together with their moments (densification), which burn's `ModuleOptimizer`, keyed
//! by parameter id, cannot do (burn-notes §5).

use burn::optim::{Adam, AdamState, Optimizer};
use burn::tensor::{Int, Tensor};

/// One optimised tensor (rows = Gaussians) and its Adam moments (`None` before the first step).
#[derive(Clone)]
pub struct ParamTensor<const D: usize> {
    /// Current value, on the training device without autodiff.
    pub value: Tensor<D>,
    /// Adam moments and step count.
    pub state: Option<AdamState<D>>,
}

impl<const D: usize> ParamTensor<D> {
    /// A parameter with no optimiser history.
    pub fn new(value: Tensor<D>) -> Self {
        Self { value, state: None }
    }

    /// One Adam step with learning rate `lr`.
    pub fn step(&mut self, adam: &Adam, lr: f64, grad: Tensor<D>) {
        let (value, state) = adam.step(lr, self.value.clone(), grad, self.state.take());
        self.value = value;
        self.state = state;
    }

    /// Keeps rows `rows` (`[M]` int indices) of the value and both moments.
    pub fn select_rows(&mut self, rows: &Tensor<1, Int>) {
        self.value = self.value.clone().select(0, rows.clone());
        if let Some(state) = &mut self.state {
            let m = &mut state.momentum;
            m.moment_1 = m.moment_1.clone().select(0, rows.clone());
            m.moment_2 = m.moment_2.clone().select(0, rows.clone());
        }
    }

    /// Appends rows to the value; their moments start at zero (Inria `cat_tensors_to_optimizer`)
    /// and they share the tensor's step count.
    pub fn append_rows(&mut self, rows: Tensor<D>) {
        if let Some(state) = &mut self.state {
            let zeros = Tensor::<D>::zeros(rows.dims(), &rows.device());
            let m = &mut state.momentum;
            m.moment_1 = Tensor::cat(vec![m.moment_1.clone(), zeros.clone()], 0);
            m.moment_2 = Tensor::cat(vec![m.moment_2.clone(), zeros], 0);
        }
        self.value = Tensor::cat(vec![self.value.clone(), rows], 0);
    }

    /// Rebuilds the rows as `[value at keep; fresh]` in one gather and one concatenation per
    /// tensor: kept rows keep their moments, fresh rows start at zero. `keep`: `[K]` row index
    /// (`None`: no row kept); `fresh`: `[F, …]` new rows (`None`: none). Densification's single
    /// assembly of survivors, clones and children: on lavapipe at 1M Gaussians each extra pass
    /// over the moments costs about a second.
    pub fn rebuild(&mut self, keep: Option<&Tensor<1, Int>>, fresh: Option<Tensor<D>>) {
        assert!(
            keep.is_some() || fresh.is_some(),
            "a rebuild keeps or adds rows (burn holds no empty tensors)"
        );
        let select = |t: &Tensor<D>| keep.map(|k| t.clone().select(0, k.clone()));
        if let Some(state) = &mut self.state {
            let zeros = fresh
                .as_ref()
                .map(|f| Tensor::<D>::zeros(f.dims(), &f.device()));
            let m = &mut state.momentum;
            m.moment_1 = join_rows(select(&m.moment_1), zeros.clone());
            m.moment_2 = join_rows(select(&m.moment_2), zeros);
        }
        self.value = join_rows(select(&self.value), fresh);
    }

    /// Zeroes both moments (Inria's opacity reset replaces the optimiser state with zeros).
    pub fn reset_moments(&mut self) {
        if let Some(state) = &mut self.state {
            let m = &mut state.momentum;
            m.moment_1 = m.moment_1.clone().zeros_like();
            m.moment_2 = m.moment_2.clone().zeros_like();
        }
    }

    /// An autodiff leaf of the value whose gradient the backward pass retains.
    pub fn leaf(&self) -> Tensor<D> {
        self.value.clone().autodiff().require_grad()
    }
}

/// `a` then `b` along rows, whichever are present (at least one is).
fn join_rows<const D: usize>(a: Option<Tensor<D>>, b: Option<Tensor<D>>) -> Tensor<D> {
    match (a, b) {
        (Some(a), Some(b)) => Tensor::cat(vec![a, b], 0),
        (Some(t), None) | (None, Some(t)) => t,
        (None, None) => unreachable!("ParamTensor::rebuild checks that one is present"),
    }
}
