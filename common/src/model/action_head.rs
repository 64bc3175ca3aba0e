//! The action head, from the encoder features (and, in AET, the attention aggregate beside them):
//! categorical logits over the environment's actions, `(rows, inputs) -> (rows, n_actions)`, or
//! with continuous actions the means of a diagonal Gaussian, `(rows, inputs) -> (rows,
//! action_dim)`, beside one learned log standard deviation per value (`log_std`, starting at 0:
//! a standard deviation of 1, half the width of the [-1, 1] range the policy acts in). Its small
//! initial gain (0.01) starts every agent near the uniform policy, or near the centre of the range.

use candle::{Module, Result, Tensor};

use super::ModelSpec;
use super::layers::Affine;
use super::vars::{Init, ModelVars};
use crate::env::ActionSpace;

pub(crate) struct ActionHead {
    layer: Affine,
    log_std: Option<Tensor>,
}

impl ActionHead {
    /// A head over `inputs` values per row (`hidden`, or `2 * hidden` with the aggregate).
    pub fn new(vb: &ModelVars, spec: &ModelSpec, inputs: usize) -> Result<Self> {
        let layer = Affine::new(vb, inputs, spec.actions.width(), 0.01, true)?;
        let log_std = match spec.actions {
            ActionSpace::Discrete { .. } => None,
            ActionSpace::Continuous { dim, .. } => {
                Some(vb.get_with_hints(dim, "log_std", Init::Zeros)?)
            }
        };
        Ok(Self { layer, log_std })
    }

    /// Its affine layer.
    pub fn layer(&self) -> &Affine {
        &self.layer
    }

    /// The log standard deviations of a continuous action, `(action_dim)`.
    pub fn log_std(&self) -> Option<&Tensor> {
        self.log_std.as_ref()
    }
}

impl Module for ActionHead {
    fn forward(&self, input: &Tensor) -> Result<Tensor> {
        self.layer.forward(input)
    }
}
