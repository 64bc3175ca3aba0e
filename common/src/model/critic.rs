//! The critic: a separate MLP from the critic input (local observation or global state, id,
//! trigger state, time; `ModelSpec::critic_in`) to one value, `(rows, critic_in) -> (rows, 1)`.

use candle::{Module, Result, Tensor};
use candle_nn::VarMap;

use super::layers::Mlp;
use super::vars::ModelVars;
use super::{ModelSpec, SQRT_2};

pub(crate) struct Critic(Mlp);

impl Critic {
    pub fn new(vb: &ModelVars, spec: &ModelSpec) -> Result<Self> {
        let h = spec.hidden;
        let widths = [spec.critic_in(), h, h, 1];
        Ok(Self(Mlp::new(
            vb,
            &widths,
            &[SQRT_2, SQRT_2, 1.0],
            spec.activation,
            false,
        )?))
    }

    /// Maps the output `v` to `v * scale + shift` for every input by rescaling the output layer
    /// (`W <- W scale`, `b <- b scale + shift`), in place in `varmap`.
    pub fn rescale_output(&self, varmap: &VarMap, scale: f64, shift: f64) -> Result<()> {
        let last = self
            .0
            .layers
            .last()
            .ok_or_else(|| candle::Error::Msg("the critic has no layers".into()))?;
        let bias = last
            .bias
            .as_ref()
            .ok_or_else(|| candle::Error::Msg("the critic's output layer has a bias".into()))?;
        let values = [
            ("weight", (&last.weight * scale)?),
            ("bias", bias.affine(scale, shift)?),
        ];
        let vars = varmap
            .data()
            .lock()
            .expect("the var map lock is never poisoned");
        for (name, value) in values {
            let key = format!("{}.{name}", last.path);
            vars.get(&key)
                .ok_or_else(|| candle::Error::Msg(format!("no variable named {key}")))?
                .set(&value)?;
        }
        Ok(())
    }
}

impl Module for Critic {
    fn forward(&self, critic_in: &Tensor) -> Result<Tensor> {
        self.0.forward(critic_in)
    }
}
