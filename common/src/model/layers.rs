//! The layers the parts are made of: an affine map and a stack of them with an activation
//! between, both candle `Module`s.

use candle::{Module, Result, Tensor};

use super::ops;
use super::vars::{Init, ModelVars};
use crate::config::Activation;

/// `x W^T + b` over the last dimension of `x` (leading dimensions are flattened into rows).
pub(crate) struct Affine {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    /// The layer's path among the variables (`critic.2`).
    pub path: String,
}

impl Affine {
    /// `vb.weight` (orthogonal, times `gain`) and, if `with_bias`, `vb.bias` (zeros).
    pub fn new(
        vb: &ModelVars,
        inputs: usize,
        outputs: usize,
        gain: f64,
        with_bias: bool,
    ) -> Result<Self> {
        let weight = vb.get_with_hints((outputs, inputs), "weight", Init::Orthogonal { gain })?;
        let bias = with_bias
            .then(|| vb.get_with_hints(outputs, "bias", Init::Zeros))
            .transpose()?;
        Ok(Self {
            weight,
            bias,
            path: vb.prefix(),
        })
    }

    /// The layer and then `activation` if there is one. With a bias, a tanh or no activation is
    /// one fused operation (`ops::dense`).
    pub fn forward_then(&self, x: &Tensor, activation: Option<Activation>) -> Result<Tensor> {
        on_rows(x, |x| {
            Ok(match (&self.bias, activation) {
                (Some(bias), None | Some(Activation::Tanh)) => {
                    ops::dense(&x, &self.weight, bias, activation == Some(Activation::Tanh))?
                }
                (bias, activation) => {
                    let y = x.matmul(&self.weight.t()?)?;
                    let y = match bias {
                        Some(bias) => ops::add_bias(&y, bias)?,
                        None => y,
                    };
                    match activation {
                        Some(Activation::Tanh) => ops::tanh_tensor(&y)?,
                        Some(Activation::Relu) => y.relu()?,
                        None => y,
                    }
                }
            })
        })
    }
}

/// `f` of `x` with its leading dimensions flattened into rows, `(rows, inputs)`, and the same
/// leading dimensions put back on its output `(rows, outputs)`.
fn on_rows(x: &Tensor, f: impl FnOnce(Tensor) -> Result<Tensor>) -> Result<Tensor> {
    let mut dims = x.dims().to_vec();
    let inputs = dims
        .pop()
        .ok_or_else(|| candle::Error::Msg("a layer needs an input with a width".into()))?;
    let rows = x.elem_count() / inputs.max(1);
    let y = f(x.reshape((rows, inputs))?)?;
    dims.push(y.dim(1)?);
    y.reshape(dims)
}

impl Module for Affine {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_then(x, None)
    }
}

/// Affine layers `vb.0`, `vb.1`, ... with the activation between them (and after the last one if
/// `activate_last`).
pub(crate) struct Mlp {
    pub layers: Vec<Affine>,
    activation: Activation,
    activate_last: bool,
}

impl Mlp {
    /// Layers from `widths[i]` to `widths[i + 1]`, initialised with `gains[i]`.
    pub fn new(
        vb: &ModelVars,
        widths: &[usize],
        gains: &[f64],
        activation: Activation,
        activate_last: bool,
    ) -> Result<Self> {
        let layers = widths
            .windows(2)
            .zip(gains)
            .enumerate()
            .map(|(i, (w, &gain))| Affine::new(&vb.pp(i), w[0], w[1], gain, true))
            .collect::<Result<_>>()?;
        Ok(Self {
            layers,
            activation,
            activate_last,
        })
    }

    /// Whether the activation follows layer `i`.
    fn activated(&self, i: usize) -> bool {
        self.activate_last || i + 1 < self.layers.len()
    }

    /// The stack's layers and then `head` (without an activation after it): with `tanh`, all of
    /// them as one fused operation (`ops::stack`), so that no gradient of the stack's output is
    /// kept between the two.
    pub fn forward_with_head(&self, x: &Tensor, head: &Affine) -> Result<Tensor> {
        run_layers(x, self.with_flags().chain([(head, false)]), self.activation)
    }

    /// Each layer with whether the activation follows it.
    fn with_flags(&self) -> impl Iterator<Item = (&Affine, bool)> + Clone {
        self.layers
            .iter()
            .enumerate()
            .map(|(i, layer)| (layer, self.activated(i)))
    }
}

/// `layers` one after another, each followed by `activation` where its flag says so: with
/// `tanh` (and every layer with a bias) as one fused operation (`ops::stack`), otherwise layer by
/// layer.
fn run_layers<'a>(
    x: &Tensor,
    layers: impl Iterator<Item = (&'a Affine, bool)> + Clone,
    activation: Activation,
) -> Result<Tensor> {
    let with_biases: Option<Vec<_>> = layers
        .clone()
        .map(|(layer, activated)| Some((&layer.weight, layer.bias.as_ref()?, activated)))
        .collect();
    if let (Activation::Tanh, Some(stack)) = (activation, with_biases) {
        return on_rows(x, |x| ops::stack(&x, &stack));
    }
    let mut x = x.clone();
    for (layer, activated) in layers {
        x = layer.forward_then(&x, activated.then_some(activation))?;
    }
    Ok(x)
}

impl Module for Mlp {
    /// With `tanh` (every layer here has a bias) the whole stack is one fused operation
    /// (`ops::stack`); otherwise layer by layer.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        run_layers(x, self.with_flags(), self.activation)
    }
}
