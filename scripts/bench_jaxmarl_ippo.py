"""IPPO (feed-forward) on JaxMARL's MPE simple_spread, used as a speed reference.

This script re-implements JaxMARL's IPPO FF MPE baseline
(`baselines/IPPO/ippo_ff_mpe.py` with `config/ippo_ff_mpe.yaml`) as one
self-contained file, so that etmapg can be measured side by side against it.
It uses the same algorithm and hyperparameters:

* parameter sharing: one actor MLP and one critic MLP (2 hidden layers of 64,
  tanh, orthogonal init with gain sqrt(2) on hidden layers, 0.01 on the actor
  output, 1.0 on the critic output, zero biases) trained with one Adam
  optimiser, the observations of all agents of all envs forming one batch;
* 16 auto-resetting vectorised envs (jaxmarl's `env.step` resets on done),
  128 steps per rollout, GAE(0.99, 0.95), 4 PPO epochs of 4 shuffled
  minibatches, clip 0.2 on both the ratio and the value, advantages normalised
  per minibatch, entropy 0.01, value 0.5, global grad-norm clip 0.5,
  LR 2.5e-4 annealed linearly to 0 per update, Adam eps 1e-5;
* the whole training is a single jitted `jax.lax.scan` over updates.

Unlike JaxMARL it runs one seed (not 10 vmapped seeds) and logs nothing
during training (JaxMARL calls a wandb `io_callback` every update).

Env steps are transitions summed over env instances (one step of one env is
one transition, whatever the number of agents), as JaxMARL's
TOTAL_TIMESTEPS: NUM_UPDATES = total_env_steps // NUM_STEPS // NUM_ENVS.

The reported return is each agent's sum of the raw env reward over one
episode, averaged over agents and over the episodes that finished during the
last 5% of updates. JaxMARL's own log wrapper multiplies the reward by the
number of agents (3) before summing; this script does not. Note that a
jaxmarl MPE episode lasts 26 transitions (`done = step >= max_steps` is
tested before the step counter is incremented, with max_steps = 25).

Prerequisites:
    python3 -m venv /opt/jaxmarl-venv && /opt/jaxmarl-venv/bin/pip install jaxmarl

Run (from the repository root):
    /opt/jaxmarl-venv/bin/python scripts/bench_jaxmarl_ippo.py --total-env-steps 10000000

Progress goes to stderr; the last stdout line is a JSON summary.
"""

import argparse
import json
import math
import sys
import time
from importlib.metadata import version
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.linen.initializers import constant, orthogonal
from flax.training.train_state import TrainState

import jaxmarl

ENV_NAME = "MPE_simple_spread_v3"
NUM_ENVS = 16
NUM_STEPS = 128
UPDATE_EPOCHS = 4
NUM_MINIBATCHES = 4
LR = 2.5e-4
ADAM_EPS = 1e-5
GAMMA = 0.99
GAE_LAMBDA = 0.95
CLIP_EPS = 0.2
ENT_COEF = 0.01
VF_COEF = 0.5
MAX_GRAD_NORM = 0.5
FINAL_FRACTION = 0.05  # share of the last updates whose episodes give the final return


def log(message):
    print(message, file=sys.stderr, flush=True)


class MLP(nn.Module):
    out_dim: int
    out_gain: float

    @nn.compact
    def __call__(self, x):
        for _ in range(2):
            x = nn.Dense(64, kernel_init=orthogonal(np.sqrt(2)), bias_init=constant(0.0))(x)
            x = nn.tanh(x)
        return nn.Dense(self.out_dim, kernel_init=orthogonal(self.out_gain), bias_init=constant(0.0))(x)


class ActorCritic(nn.Module):
    """Shared by all agents: returns action logits and the state value."""

    num_actions: int

    @nn.compact
    def __call__(self, obs):
        logits = MLP(self.num_actions, 0.01, name="actor")(obs)
        value = MLP(1, 1.0, name="critic")(obs)
        return logits, jnp.squeeze(value, axis=-1)


class Transition(NamedTuple):
    obs: jnp.ndarray
    action: jnp.ndarray
    log_prob: jnp.ndarray
    value: jnp.ndarray
    reward: jnp.ndarray
    done: jnp.ndarray


def action_log_prob(logits, action):
    log_probs = jax.nn.log_softmax(logits)
    return jnp.take_along_axis(log_probs, action[..., None], axis=-1)[..., 0]


def entropy(logits):
    log_probs = jax.nn.log_softmax(logits)
    return -jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1)


def make_train(num_updates):
    """Build the training function; its output holds per-update episode statistics."""
    env = jaxmarl.make(ENV_NAME)
    agents = env.agents
    num_agents = env.num_agents
    num_actors = num_agents * NUM_ENVS
    batch_size = num_actors * NUM_STEPS
    network = ActorCritic(env.action_space(agents[0]).n)

    def batchify(per_agent):
        """Dict of (NUM_ENVS, ...) arrays -> (num_actors, ...), agent-major."""
        stacked = jnp.stack([per_agent[a] for a in agents])
        return stacked.reshape((num_actors,) + stacked.shape[2:])

    def unbatchify(actions):
        actions = actions.reshape((num_agents, NUM_ENVS))
        return {a: actions[i] for i, a in enumerate(agents)}

    def lr_schedule(count):
        update_index = count // (UPDATE_EPOCHS * NUM_MINIBATCHES)
        return LR * (1.0 - update_index / num_updates)

    def loss_fn(params, batch, advantages, targets):
        logits, value = network.apply(params, batch.obs)
        log_prob = action_log_prob(logits, batch.action)

        value_clipped = batch.value + jnp.clip(value - batch.value, -CLIP_EPS, CLIP_EPS)
        value_loss = 0.5 * jnp.maximum(
            jnp.square(value - targets), jnp.square(value_clipped - targets)
        ).mean()

        ratio = jnp.exp(log_prob - batch.log_prob)
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        policy_loss = -jnp.minimum(
            ratio * advantages,
            jnp.clip(ratio, 1.0 - CLIP_EPS, 1.0 + CLIP_EPS) * advantages,
        ).mean()

        return policy_loss + VF_COEF * value_loss - ENT_COEF * entropy(logits).mean()

    grad_fn = jax.grad(loss_fn)

    def train(rng):
        rng, init_rng, reset_rng, runner_rng = jax.random.split(rng, 4)
        params = network.init(init_rng, jnp.zeros(env.observation_space(agents[0]).shape))
        tx = optax.chain(
            optax.clip_by_global_norm(MAX_GRAD_NORM),
            optax.adam(learning_rate=lr_schedule, eps=ADAM_EPS),
        )
        train_state = TrainState.create(apply_fn=network.apply, params=params, tx=tx)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(reset_rng, NUM_ENVS))
        episode_return = jnp.zeros(num_actors)

        def env_step(carry, _):
            train_state, env_state, obs, episode_return, rng = carry
            rng, action_rng, step_rng = jax.random.split(rng, 3)

            obs_batch = batchify(obs)
            logits, value = network.apply(train_state.params, obs_batch)
            action = jax.random.categorical(action_rng, logits)
            log_prob = action_log_prob(logits, action)

            obs, env_state, reward, done, _ = jax.vmap(env.step)(
                jax.random.split(step_rng, NUM_ENVS), env_state, unbatchify(action)
            )
            reward = batchify(reward)
            done = batchify(done).astype(jnp.float32)

            episode_return = episode_return + reward
            finished_return = jnp.sum(episode_return * done)
            finished_count = jnp.sum(done)
            episode_return = episode_return * (1.0 - done)

            transition = Transition(obs_batch, action, log_prob, value, reward, done)
            carry = (train_state, env_state, obs, episode_return, rng)
            return carry, (transition, finished_return, finished_count)

        def gae(traj, last_value):
            def step_back(carry, t):
                advantage, next_value = carry
                not_done = 1.0 - t.done
                delta = t.reward + GAMMA * next_value * not_done - t.value
                advantage = delta + GAMMA * GAE_LAMBDA * not_done * advantage
                return (advantage, t.value), advantage

            _, advantages = jax.lax.scan(
                step_back, (jnp.zeros_like(last_value), last_value), traj, reverse=True, unroll=8
            )
            return advantages, advantages + traj.value

        def update_minibatch(train_state, minibatch):
            grads = grad_fn(train_state.params, *minibatch)
            return train_state.apply_gradients(grads=grads), None

        def update_epoch(carry, _):
            train_state, samples, rng = carry
            rng, perm_rng = jax.random.split(rng)
            permutation = jax.random.permutation(perm_rng, batch_size)
            minibatches = jax.tree.map(
                lambda x: jnp.take(x, permutation, axis=0).reshape(
                    (NUM_MINIBATCHES, -1) + x.shape[1:]
                ),
                samples,
            )
            train_state, _ = jax.lax.scan(update_minibatch, train_state, minibatches)
            return (train_state, samples, rng), None

        def update_step(carry, _):
            carry, (traj, finished_return, finished_count) = jax.lax.scan(
                env_step, carry, None, NUM_STEPS
            )
            train_state, env_state, obs, episode_return, rng = carry

            _, last_value = network.apply(train_state.params, batchify(obs))
            advantages, targets = gae(traj, last_value)

            samples = jax.tree.map(
                lambda x: x.reshape((batch_size,) + x.shape[2:]), (traj, advantages, targets)
            )
            (train_state, _, rng), _ = jax.lax.scan(
                update_epoch, (train_state, samples, rng), None, UPDATE_EPOCHS
            )
            carry = (train_state, env_state, obs, episode_return, rng)
            return carry, (finished_return.sum(), finished_count.sum())

        carry = (train_state, env_state, obs, episode_return, runner_rng)
        _, (returns, counts) = jax.lax.scan(update_step, carry, None, num_updates)
        return {"finished_return_sum": returns, "finished_agent_episodes": counts}

    return train


def mean_return_per_agent(stats, updates):
    """Mean per-agent episode return over the episodes finished in `updates`."""
    return float(
        stats["finished_return_sum"][updates].sum() / stats["finished_agent_episodes"][updates].sum()
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-env-steps", type=int, default=10_000_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    num_updates = args.total_env_steps // NUM_STEPS // NUM_ENVS
    if num_updates < 1:
        parser.error(f"--total-env-steps must be at least {NUM_STEPS * NUM_ENVS}")
    env_steps = num_updates * NUM_STEPS * NUM_ENVS
    log(f"{ENV_NAME}: {num_updates} updates = {env_steps} env steps on {jax.devices()}")

    start = time.perf_counter()
    train = make_train(num_updates)
    rng = jax.random.PRNGKey(args.seed)
    compile_start = time.perf_counter()
    compiled = jax.jit(train).lower(rng).compile()
    compile_seconds = time.perf_counter() - compile_start
    log(f"compiled in {compile_seconds:.1f} s, training...")
    stats = jax.block_until_ready(compiled(rng))
    seconds = time.perf_counter() - start

    stats = jax.tree.map(np.asarray, stats)
    window = max(1, math.ceil(FINAL_FRACTION * num_updates))
    initial_return = mean_return_per_agent(stats, slice(0, window))
    final_return = mean_return_per_agent(stats, slice(num_updates - window, num_updates))
    log(
        f"done in {seconds:.1f} s ({env_steps / seconds:.0f} env steps/s); return per agent: "
        f"first {window} updates {initial_return:.2f}, last {window} updates {final_return:.2f}"
    )

    print(
        json.dumps(
            {
                "impl": "jaxmarl-ippo",
                "jaxmarl_version": version("jaxmarl"),
                "jax_version": jax.__version__,
                "env": ENV_NAME,
                "num_envs": NUM_ENVS,
                "num_steps": NUM_STEPS,
                "env_steps": env_steps,
                "seconds": seconds,
                "compile_seconds": compile_seconds,
                "env_steps_per_s": env_steps / seconds,
                "final_return_per_agent": final_return,
            }
        )
    )


if __name__ == "__main__":
    main()
