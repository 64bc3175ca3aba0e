//! AET's communication: a message encoder over the observation (and id) an agent had at its last
//! event, and multi-head scaled dot-product attention from each agent's encoder features over
//! the board of every agent's latest message, whose aggregate `b_i` the action head reads.

use candle::{D, Module, Result, Tensor};

use super::layers::Affine;
use super::ops;
use super::vars::ModelVars;
use super::{ModelSpec, SQRT_2};
use crate::config::Activation;

thread_local! {
    /// Candle's graph in place of `ops::attend` on this thread, where both could run: for the
    /// tests that compare the two.
    pub(crate) static GRAPH_ONLY: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

pub(crate) struct MessageAttention {
    message: Affine,
    /// The leading columns of a board entry the message encoder reads.
    message_in: usize,
    query: Affine,
    key: Affine,
    value: Affine,
    output: Affine,
    heads: usize,
    activation: Activation,
}

impl MessageAttention {
    pub fn new(vb: &ModelVars, spec: &ModelSpec) -> Result<Self> {
        let h = spec.hidden;
        Ok(Self {
            message: Affine::new(&vb.pp("message"), spec.message_in(), h, SQRT_2, true)?,
            message_in: spec.message_in(),
            query: Affine::new(&vb.pp("query"), h, h, 1.0, true)?,
            // A key bias adds the same q.b to every score of a query, which the softmax cancels:
            // it could never learn, so there is none.
            key: Affine::new(&vb.pp("key"), h, h, 1.0, false)?,
            value: Affine::new(&vb.pp("value"), h, h, 1.0, true)?,
            output: Affine::new(&vb.pp("output"), h, h, 1.0, true)?,
            heads: spec.heads,
            activation: spec.activation,
        })
    }

    /// Messages of a board. `board_in: (boards, n_agents, actor_in) -> (boards, n_agents,
    /// hidden)`, of its leading `message_in` columns.
    pub fn messages(&self, board_in: &Tensor) -> Result<Tensor> {
        if board_in.dim(D::Minus1)? == self.message_in {
            return self.message.forward_then(board_in, Some(self.activation));
        }
        let read = board_in
            .narrow(D::Minus1, 0, self.message_in)?
            .contiguous()?;
        self.message.forward_then(&read, Some(self.activation))
    }

    /// The aggregates: in each group, every query attends over the entries of that group's
    /// board its mask row leaves (all without a mask). `features: (groups, queries, hidden)`,
    /// `messages: (groups, n_agents, hidden)`, `mask: (groups, queries, n_agents)` added to the
    /// scores of every head `-> (groups, queries, hidden)`. As one operation (`ops::attend`)
    /// where it gives the graph's bits, else as candle's graph.
    pub fn attend(
        &self,
        features: &Tensor,
        messages: &Tensor,
        mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        let (groups, queries, hidden) = features.dims3()?;
        let n = messages.dim(1)?;
        let heads = self.heads;
        let d = hidden / heads;
        let (q, k, v) = (
            self.query.forward(features)?,
            self.key.forward(messages)?,
            self.value.forward(messages)?,
        );
        if !GRAPH_ONLY.get() && ops::attend::fits(queries, n, d) {
            return self
                .output
                .forward(&ops::attend::attend(&q, &k, &v, heads, mask)?);
        }
        let split = |t: Tensor, len: usize| {
            t.reshape((groups, len, heads, d))?
                .transpose(1, 2)?
                .contiguous()
        };
        let (q, k, v) = (split(q, queries)?, split(k, n)?, split(v, n)?);
        let mut scores = (q.matmul(&k.transpose(2, 3)?.contiguous()?)? / (d as f64).sqrt())?;
        if let Some(mask) = mask {
            scores = scores.broadcast_add(&mask.unsqueeze(1)?)?;
        }
        let weights = candle_nn::ops::softmax(&scores, D::Minus1)?;
        let mixed = weights
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((groups, queries, hidden))?;
        self.output.forward(&mixed)
    }

    /// Keys and values of messages, `(rows, hidden)` each: computed once per board entry, for
    /// [`Self::attend_read`] to gather.
    pub fn keys_values(&self, messages: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((self.key.forward(messages)?, self.value.forward(messages)?))
    }

    /// The aggregates of queries that each read their own `width` entries (gathered keys and
    /// values): `features: (queries, hidden)`, `keys`, `values: (queries, width, hidden)`,
    /// `mask: (queries, width)` added to the scores of every head `-> (queries, hidden)`. One
    /// query per set of entries: the scores and the mix are element-wise products summed, not
    /// matrix products (a batch of one-row products costs more than it computes).
    pub fn attend_read(
        &self,
        features: &Tensor,
        keys: &Tensor,
        values: &Tensor,
        mask: &Tensor,
    ) -> Result<Tensor> {
        let (queries, width, hidden) = keys.dims3()?;
        let heads = self.heads;
        let d = hidden / heads;
        let q = self
            .query
            .forward(features)?
            .reshape((queries, 1, heads, d))?;
        let k = keys.reshape((queries, width, heads, d))?;
        let v = values.reshape((queries, width, heads, d))?;
        // (queries, width, heads) -> (queries, heads, width), the entries last for the softmax.
        let scores = (q.broadcast_mul(&k)?.sum(D::Minus1)? / (d as f64).sqrt())?
            .transpose(1, 2)?
            .broadcast_add(&mask.unsqueeze(1)?)?;
        let weights = candle_nn::ops::softmax(&scores, D::Minus1)?
            .transpose(1, 2)?
            .unsqueeze(3)?;
        let mixed = weights
            .broadcast_mul(&v)?
            .sum(1)?
            .reshape((queries, hidden))?;
        self.output.forward(&mixed)
    }
}
