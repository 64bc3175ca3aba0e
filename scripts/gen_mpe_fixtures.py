"""Generate the MPE reference fixtures used by our replay tests.

Drives the Python reference implementation `mpe2` 1.1.1 from explicit initial
states (by overwriting mpe2's state) and records, for each
case, the initial observations and, per step, the observations, rewards, agent
positions/velocities and the truncation flag.  Before anything is written the
driver is checked against the hand-checked golden values.

Prerequisite:  pip install mpe2==1.1.1
Run (from the repository root):  python3 scripts/gen_mpe_fixtures.py
Output:  tests/fixtures/mpe_reference.json  (deterministic: fixed numpy seed)
"""

import json
from pathlib import Path

import numpy as np
from mpe2 import simple_reference_v3, simple_spread_v3

MPE2_VERSION = "1.1.1"
SEED = 20240613
OUT_PATH = Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "mpe_reference.json"

SPREAD_ACTIONS = 5
REFERENCE_ACTIONS = 50
REFERENCE_LANDMARKS = 3


def make_env(env, params):
    continuous = params.get("continuous_actions", False)
    if env == "simple_spread":
        return simple_spread_v3.parallel_env(
            N=params["n_agents"],
            local_ratio=params["local_ratio"],
            max_cycles=params["max_cycles"],
            continuous_actions=continuous,
        )
    return simple_reference_v3.parallel_env(
        local_ratio=params["local_ratio"],
        max_cycles=params["max_cycles"],
        continuous_actions=continuous,
    )


def as_action(action):
    """A fixture action as mpe2 takes it: an int, or a float32 array (a list in the fixture)."""
    return np.array(action, dtype=np.float32) if isinstance(action, list) else action


def floats(values):
    """Exact float64 values of a (float32 or float64) 1-D array, as Python floats."""
    return [float(x) for x in values]


def run_case(env, params, state, actions):
    """Replay `actions` from `state` in mpe2 and return the `expected` document."""
    penv = make_env(env, params)
    penv.reset(seed=0)
    raw = penv.unwrapped
    world = raw.world
    for agent, pos, vel in zip(world.agents, state["agent_pos"], state["agent_vel"], strict=True):
        agent.state.p_pos = np.array(pos, dtype=np.float64)
        agent.state.p_vel = np.array(vel, dtype=np.float64)
        agent.state.c = np.zeros(world.dim_c)
    for landmark, pos in zip(world.landmarks, state["landmark_pos"], strict=True):
        landmark.state.p_pos = np.array(pos, dtype=np.float64)
        landmark.state.p_vel = np.zeros(world.dim_p)
    if env == "simple_reference":
        for i, agent in enumerate(world.agents):
            agent.goal_a = world.agents[1 - i]
            agent.goal_b = world.landmarks[state["goals"][i]]

    names = penv.possible_agents
    expected = {"initial_obs": [floats(raw.observe(n)) for n in names], "steps": []}
    for acts in actions:
        step_actions = {n: as_action(a) for n, a in zip(names, acts, strict=True)}
        obs, rew, _term, trunc, _info = penv.step(step_actions)
        assert len(set(trunc.values())) == 1, "agents disagree on truncation"
        expected["steps"].append(
            {
                "obs": [floats(obs[n]) for n in names],
                "rewards": [float(rew[n]) for n in names],
                "agent_pos": [floats(a.state.p_pos) for a in world.agents],
                "agent_vel": [floats(a.state.p_vel) for a in world.agents],
                "truncated": bool(trunc[names[0]]),
            }
        )
    penv.close()
    return expected


def check_golden_values():
    """Reproduce the hand-checked golden values exactly (compared with ==)."""
    landmarks = [[0.5, 0.5], [-0.5, -0.5], [0.9, -0.1]]

    spread_pos = [[0.0, 0.0], [0.2, 0.1], [-0.5, 0.5]]
    spread = run_case(
        "simple_spread",
        {"n_agents": 3, "local_ratio": 0.5, "max_cycles": 25},
        {"agent_pos": spread_pos, "agent_vel": [[0.0, 0.0]] * 3, "landmark_pos": landmarks},
        [[2, 4, 0], [1, 3, 3]],
    )
    s1, s2 = spread["steps"]
    assert s1["agent_pos"] == spread_pos
    assert s1["agent_vel"] == [
        [-0.18328157299974723, -0.3416407864998736],
        [0.6832815729997472, 0.8416407864998736],
        [-1.1098298142995028e-179, 1.1098298142995028e-179],
    ]
    assert s1["rewards"] == [-1.4675588850572996, -1.4675588850572996, -0.9675588850572996]
    assert s2["agent_pos"][0] == [-0.018328157299974723, -0.03416407864998736]
    assert s2["agent_vel"][0] == [-1.3207427527495577, -0.5978713763747788]
    assert s2["rewards"] == [-0.8772113767607012] * 3

    reference = run_case(
        "simple_reference",
        {"local_ratio": 0.5, "max_cycles": 25},
        {
            "agent_pos": [[0.0, 0.0], [0.3, -0.4]],
            "agent_vel": [[0.0, 0.0]] * 2,
            "landmark_pos": landmarks,
            "goals": [2, 0],
        },
        [[7, 49], [2, 3]],
    )
    r1, r2 = reference["steps"]
    e1, e9 = np.eye(10, dtype=np.float32)[[1, 9]]
    assert r1["agent_vel"] == [[0.5, 0.0], [0.0, 0.5]]
    assert r1["rewards"] == [-0.6798919902340896, -0.6980351842023949]
    obs0 = np.concatenate([np.float32([0.5, 0, 0.5, 0.5, -0.5, -0.5, 0.9, -0.1, 0.25, 0.25, 0.75]), e9])
    assert r1["obs"][0] == floats(obs0)
    assert r1["obs"][1][-10:] == floats(e1)  # agent 1 hears agent 0's symbol k=1
    assert r2["agent_pos"] == [[0.05, 0.0], [0.3, -0.35000000000000003]]
    assert r2["agent_vel"] == [[0.875, 0.0], [0.0, -0.125]]
    assert r2["rewards"] == [-0.6556703005884215, -0.6670109017652641]


def draw_state(rng, n_agents, n_landmarks, close, moving):
    half = 0.3 if close else 1.0
    vel = rng.uniform(-1, 1, (n_agents, 2)) if moving else np.zeros((n_agents, 2))
    return {
        "agent_pos": rng.uniform(-half, half, (n_agents, 2)).tolist(),
        "agent_vel": vel.tolist(),
        "landmark_pos": rng.uniform(-1, 1, (n_landmarks, 2)).tolist(),
    }


def make_case(env, params, state, actions):
    return {
        "env": env,
        "params": params,
        "state": state,
        "actions": actions,
        "expected": run_case(env, params, state, actions),
    }


def spread_case(rng, n_agents, local_ratio, max_cycles, n_steps, close, moving):
    params = {"n_agents": n_agents, "local_ratio": local_ratio, "max_cycles": max_cycles}
    state = draw_state(rng, n_agents, n_agents, close, moving)
    actions = rng.integers(0, SPREAD_ACTIONS, (n_steps, n_agents)).tolist()
    return make_case("simple_spread", params, state, actions)


def reference_case(rng, local_ratio, close, moving):
    params = {"local_ratio": local_ratio, "max_cycles": 25}
    state = draw_state(rng, 2, REFERENCE_LANDMARKS, close, moving)
    state["goals"] = rng.integers(0, REFERENCE_LANDMARKS, 2).tolist()
    actions = rng.integers(0, REFERENCE_ACTIONS, (25, 2)).tolist()
    return make_case("simple_reference", params, state, actions)


def continuous_actions(rng, n_steps, n_agents, dim):
    """float32 action values, a fifth of them outside [0, 1] so that the clipping is exercised."""
    values = rng.uniform(-0.25, 1.25, (n_steps, n_agents, dim)).astype(np.float32)
    return [[floats(agent) for agent in step] for step in values]


def continuous_spread_case(rng, n_agents, close, moving):
    params = {"n_agents": n_agents, "local_ratio": 0.5, "max_cycles": 25, "continuous_actions": True}
    state = draw_state(rng, n_agents, n_agents, close, moving)
    return make_case("simple_spread", params, state, continuous_actions(rng, 25, n_agents, 5))


def continuous_reference_case(rng, close, moving):
    params = {"local_ratio": 0.5, "max_cycles": 25, "continuous_actions": True}
    state = draw_state(rng, 2, REFERENCE_LANDMARKS, close, moving)
    state["goals"] = rng.integers(0, REFERENCE_LANDMARKS, 2).tolist()
    return make_case("simple_reference", params, state, continuous_actions(rng, 25, 2, 15))


def build_cases(rng):
    # Episode i: close-packed agents when i is even, nonzero initial velocities when i % 4 >= 2.
    cases = [spread_case(rng, 3, 0.5, 25, 25, i % 2 == 0, i % 4 >= 2) for i in range(20)]

    # (max_cycles, n_steps): a full episode, a short truncated one, and one stopped before truncation.
    lengths = [(25, 25), (10, 10), (25, 7)]
    local_ratios = [0.0, 0.25, 1.0]
    for k, n_agents in enumerate([1, 2, 5]):
        for j, (max_cycles, n_steps) in enumerate(lengths):
            local_ratio = local_ratios[(j + k) % 3]
            cases.append(spread_case(rng, n_agents, local_ratio, max_cycles, n_steps, j != 1, j == 2))

    cases += [reference_case(rng, 0.5, i % 2 == 0, i % 4 >= 2) for i in range(20)]
    cases += [reference_case(rng, lr, True, False) for lr in (0.0, 1.0, 0.3)]

    # Larger teams: N = 6 and 10, close-packed at rest and spread out moving (drawn last, so the
    # cases above keep their values).
    for n_agents in (6, 10):
        cases += [spread_case(rng, n_agents, 0.5, 25, 25, close, moving)
                  for close, moving in ((True, False), (False, True))]

    # Continuous actions (drawn after all the discrete cases): 3 and 6 agents of simple_spread and
    # simple_reference, close-packed at rest and spread out moving.
    for close, moving in ((True, False), (False, True)):
        cases += [continuous_spread_case(rng, n_agents, close, moving) for n_agents in (3, 6)]
        cases.append(continuous_reference_case(rng, close, moving))
    return cases


def main():
    check_golden_values()
    print("golden values: OK")

    cases = build_cases(np.random.default_rng(SEED))
    doc = {"generator": "scripts/gen_mpe_fixtures.py", "mpe2_version": MPE2_VERSION, "cases": cases}
    # allow_nan=False makes json raise on any NaN or infinity.
    text = json.dumps(doc, allow_nan=False, separators=(",", ":"))
    OUT_PATH.parent.mkdir(parents=True, exist_ok=True)
    OUT_PATH.write_text(text + "\n")
    print(f"wrote {len(cases)} cases, {len(text) + 1} bytes to {OUT_PATH}")


if __name__ == "__main__":
    main()
