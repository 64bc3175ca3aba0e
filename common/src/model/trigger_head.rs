//! The trigger head: one logit for "decide again now", from the encoder features beside the
//! trigger-only inputs (the error `o(k) - o(t_j)`, the held action one-hot, the age),
//! `(rows, hidden + trigger_in) -> (rows, 1)`. Only in the `learned` and `attention` modes.

use candle::{Device, Module, Result, Tensor};

use super::layers::Mlp;
use super::vars::ModelVars;
use super::{ModelSpec, SQRT_2};

pub(crate) struct TriggerHead(Mlp);

impl TriggerHead {
    pub fn new(vb: &ModelVars, spec: &ModelSpec) -> Result<Self> {
        let h = spec.hidden;
        let widths = [h + spec.trigger_in(), h, 1];
        let head = Mlp::new(vb, &widths, &[SQRT_2, 0.01], spec.activation, false)?;
        // The output weights are near zero, so the bias alone sets the head's initial firing
        // probability: logit(trigger_init_rate) (`trigger.fire_floor` mixes its floor in on top).
        let rate = spec.trigger_init_rate;
        if let Some(bias) = head.layers.last().and_then(|l| l.bias.as_ref()) {
            let logit = (rate / (1.0 - rate)).ln() as f32;
            bias.slice_set(&Tensor::new(&[logit], &Device::Cpu)?, 0, 0)?;
        }
        Ok(Self(head))
    }
}

impl Module for TriggerHead {
    fn forward(&self, input: &Tensor) -> Result<Tensor> {
        self.0.forward(input)
    }
}
