//! How the model's variables come to be: a candle `VarBuilder` whose backend creates each
//! variable the first time a part asks for it, initialised from the run's seeded stream
//! ([`super::init`]; candle's own generator cannot be seeded), and registers it in the model's
//! `VarMap` under the part's path (`critic.2.weight`). Parts take a [`ModelVars`] narrowed to
//! their name with `vb.pp(..)`, as candle models do; the draws follow the order in which the
//! parts ask, so the same spec and seed give the same weights.

use std::sync::Mutex;

use candle::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::VarMap;
use candle_nn::var_builder::{Backend, VarBuilderArgs};

use super::init::orthogonal;
use crate::rng::Rng;

/// How a new variable starts.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub enum Init {
    /// All zeros (the biases).
    #[default]
    Zeros,
    /// An orthogonal `(outputs, inputs)` matrix times `gain` (the weights).
    Orthogonal { gain: f64 },
}

/// The backend of [`ModelVars`]: a `VarMap` filled on demand from a seeded stream.
pub struct SeededVars {
    varmap: VarMap,
    rng: Mutex<Rng>,
}

impl Backend for SeededVars {
    type Hints = Init;

    fn get(
        &self,
        shape: Shape,
        name: &str,
        init: Init,
        dtype: DType,
        dev: &Device,
    ) -> Result<Tensor> {
        let mut vars = self
            .varmap
            .data()
            .lock()
            .expect("the var map lock is never poisoned");
        if let Some(var) = vars.get(name) {
            if var.shape() != &shape {
                candle::bail!("{name} is {:?}, asked for as {shape:?}", var.shape());
            }
            return Ok(var.as_tensor().clone());
        }
        let var = match init {
            Init::Zeros => Var::zeros(shape, dtype, dev)?,
            Init::Orthogonal { gain } => {
                let (outputs, inputs) = shape.dims2()?;
                let mut rng = self
                    .rng
                    .lock()
                    .expect("the init stream's lock is never poisoned");
                let values = orthogonal(outputs, inputs, gain, &mut rng);
                Var::from_tensor(
                    &Tensor::from_vec(values, (outputs, inputs), dev)?.to_dtype(dtype)?,
                )?
            }
        };
        vars.insert(name.to_string(), var.clone());
        Ok(var.as_tensor().clone())
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        let vars = self
            .varmap
            .data()
            .lock()
            .expect("the var map lock is never poisoned");
        match vars.get(name) {
            Some(var) => Ok(var.as_tensor().clone()),
            None => candle::bail!("no variable named {name}"),
        }
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap
            .data()
            .lock()
            .expect("the var map lock is never poisoned")
            .contains_key(name)
    }
}

/// What the model's parts are built from.
pub type ModelVars<'a> = VarBuilderArgs<'a, SeededVars>;

/// A builder that registers new variables in `varmap`, drawing from stream `seed`.
pub fn model_vars(varmap: &VarMap, seed: u64) -> ModelVars<'static> {
    ModelVars::new_with_args(
        SeededVars {
            varmap: varmap.clone(),
            rng: Mutex::new(Rng::stream(seed, 0x1417)),
        },
        DType::F32,
        &Device::Cpu,
    )
}
