//! The action head: categorical logits over the environment's actions from the encoder features
//! (and, in AET, the attention aggregate beside them), `(rows, inputs) -> (rows, n_actions)`.
//! Its small initial gain (0.01) starts every agent near the uniform policy.

use candle::{Module, Result, Tensor};

use super::ModelSpec;
use super::layers::Affine;
use super::vars::ModelVars;

pub(crate) struct ActionHead(Affine);

impl ActionHead {
    /// A head over `inputs` values per row (`hidden`, or `2 * hidden` with the aggregate).
    pub fn new(vb: &ModelVars, spec: &ModelSpec, inputs: usize) -> Result<Self> {
        Ok(Self(Affine::new(vb, inputs, spec.n_actions, 0.01, true)?))
    }
}

impl Module for ActionHead {
    fn forward(&self, input: &Tensor) -> Result<Tensor> {
        self.0.forward(input)
    }
}
