//! The encoder: an MLP over the agent's observation and id, `(rows, actor_in) -> (rows,
//! hidden)`, feeding both heads (and, in AET, the attention's queries).

use candle::{Module, Result, Tensor};

use super::layers::{Affine, Mlp};
use super::vars::ModelVars;
use super::{ModelSpec, SQRT_2};

pub(crate) struct Encoder(Mlp);

impl Encoder {
    pub fn new(vb: &ModelVars, spec: &ModelSpec) -> Result<Self> {
        let h = spec.hidden;
        let widths = [spec.actor_in(), h, h];
        Ok(Self(Mlp::new(
            vb,
            &widths,
            &[SQRT_2, SQRT_2],
            spec.activation,
            true,
        )?))
    }

    /// The encoder and then `head` as one operation ([`Mlp::forward_with_head`]).
    pub fn forward_with_head(&self, obs_in: &Tensor, head: &Affine) -> Result<Tensor> {
        self.0.forward_with_head(obs_in, head)
    }
}

impl Module for Encoder {
    fn forward(&self, obs_in: &Tensor) -> Result<Tensor> {
        self.0.forward(obs_in)
    }
}
