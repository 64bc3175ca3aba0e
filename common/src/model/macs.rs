//! Multiply-adds per row of the model's weight matrices, by part: what `etmapg bench flops`
//! counts the training's arithmetic from, and what the update balances its threads by.
//!
//! A dense layer of `in x out` weights costs `in out` multiply-adds per row. Element-wise work
//! (activations, softmax, the loss's terms) is left out.

use super::{ModelSpec, Part, PolicyModel};
use crate::config::TriggerMode;

/// Multiply-adds per row of each part's weight matrices (`attention` split into what runs per
/// board entry and per query).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Macs {
    pub encoder: f64,
    pub action_head: f64,
    pub trigger_head: f64,
    pub critic: f64,
    /// The message: per board entry.
    pub message: f64,
    /// Key and value: per entry a query reads.
    pub key_value: f64,
    /// Query and output: per query; the scores and the mix add `2 n hidden`.
    pub per_query: f64,
}

/// Multiply-adds per sample (one agent at one env step) of the update's forward pass, apart by
/// the two parts of the loss its gradient threads differentiate.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PartMacs {
    /// The policy's terms: encoder, heads, attention.
    pub actor: f64,
    /// The value loss: the critic.
    pub critic: f64,
}

impl Macs {
    pub fn of(model: &PolicyModel) -> Self {
        let mut macs = Macs::default();
        for (name, var) in model.named_vars() {
            let dims = var.dims();
            if !name.ends_with(".weight") || dims.len() != 2 {
                continue;
            }
            let m = (dims[0] * dims[1]) as f64;
            match Part::of(&name) {
                Some(Part::Encoder) => macs.encoder += m,
                Some(Part::ActionHead) => macs.action_head += m,
                Some(Part::TriggerHead) => macs.trigger_head += m,
                Some(Part::Critic) => macs.critic += m,
                Some(Part::Attention) if name.starts_with("attention.message.") => {
                    macs.message += m
                }
                Some(Part::Attention)
                    if ["key", "value"]
                        .iter()
                        .any(|p| name.starts_with(&format!("attention.{p}."))) =>
                {
                    macs.key_value += m
                }
                Some(Part::Attention) => macs.per_query += m,
                None => {}
            }
        }
        macs
    }

    /// The attention's multiply-adds per query that reads `read` board entries: its query and
    /// output, and the scores and mix of each entry read (0 outside AET).
    pub fn attention_per_query(&self, spec: &ModelSpec, read: f64) -> f64 {
        if spec.mode == TriggerMode::Attention {
            self.per_query + read * 2.0 * spec.hidden as f64
        } else {
            0.0
        }
    }

    /// The update's forward pass per sample, each query reading `read` entries: the actor's
    /// part holds the encoder, the heads (the trigger head with a learned trigger), the
    /// attention and, in AET, the sample's own board entry (its message, key and value, computed
    /// once per env step for each agent); the critic's part the critic.
    pub fn update_forward_per_sample(&self, spec: &ModelSpec, read: f64) -> PartMacs {
        let trigger = if spec.mode.learns_trigger() {
            self.trigger_head
        } else {
            0.0
        };
        let entry = if spec.mode == TriggerMode::Attention {
            self.message + self.key_value
        } else {
            0.0
        };
        PartMacs {
            actor: self.encoder
                + self.action_head
                + trigger
                + self.attention_per_query(spec, read)
                + entry,
            critic: self.critic,
        }
    }
}
