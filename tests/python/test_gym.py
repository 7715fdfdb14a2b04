"""The Python package (`pip install ./python`): Gymnasium's own checker, bit-for-bit episodes
against `acssil eval --trace`, the vectorised reward, the vector env, and refusals with the
command line's messages. Usage: test_gym.py ACSSIL_BINARY"""
import json
import os
import tempfile
import warnings

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import acssil
from harness import ROOT, cli, main, test

# The observations are unbounded by nature; check_env's advice about infinite bounds is noise here.
warnings.filterwarnings("ignore", message=".*(infinity|too low|too high).*")


@test
def gymnasium_check_env_passes_for_every_task():
    for env_id in acssil.ENV_IDS:
        env = gym.make(env_id)
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=3)
        assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
        assert env.action_space.low.min() == -1 and env.action_space.high.max() == 1
        for t in range(50):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert not terminated and truncated == (t == 49), (t, truncated)
            assert "is_success" in info


@test
def reset_seed_and_the_expert_give_the_cli_trace_bit_for_bit():
    for env_id, task in acssil.ENV_IDS.items():
        seed = 7
        with tempfile.TemporaryDirectory() as d:
            trace = os.path.join(d, "trace.jsonl")
            o = cli("eval", "--policy", "expert", "--task", task, "--episodes", "1", "--seed", str(seed), "--trace", trace)
            assert o.returncode == 0, o.stderr
            rows = [json.loads(line) for line in open(trace)]
        env = gym.make(env_id).unwrapped
        obs, _ = env.reset(seed=seed)
        success = 0.0
        for row in rows:
            want = np.array(row["observation"], dtype=np.float32)
            assert np.array_equal(obs["observation"].view(np.uint32), want.view(np.uint32)), (task, row["t"])
            assert np.array_equal(obs["desired_goal"], np.array(row["desired_goal"], dtype=np.float32))
            action = env.expert_action()
            assert np.array_equal(action, np.array(row["action"], dtype=np.float32)), (task, row["t"])
            obs, reward, _, _, info = env.step(action)
            assert reward == row["reward"]
            success = info["is_success"]
        assert success == 1.0, f"the expert reaches {task}'s goal from Python"


@test
def compute_reward_equals_the_env_reward_on_10000_relabelled_goals():
    rng = np.random.default_rng(0)
    for env_id in acssil.ENV_IDS:
        env = gym.make(env_id).unwrapped
        ags, goals, rewards = [], [], []
        episode = 0
        while len(ags) < 10_000:
            obs, _ = env.reset(seed=episode)
            achieved = [obs["achieved_goal"]]
            expert = episode % 2 == 0  # half expert (successes), half random (failures)
            for _ in range(50):
                action = env.expert_action() if expert else env.action_space.sample()
                obs, reward, _, _, info = env.step(action)
                achieved.append(obs["achieved_goal"])
                # The env's own reward at its goal...
                ags.append(obs["achieved_goal"]); goals.append(obs["desired_goal"]); rewards.append(reward)
            # ...and HER's relabelling: a later achieved goal as the goal, rewarded by the env's
            # rule as the env would if that were its goal (a goal it reached: 0).
            for t in range(1, 51):
                future = achieved[rng.integers(t, 51)]
                ags.append(achieved[t]); goals.append(future); rewards.append(None)
            episode += 1
        ag, g = np.array(ags), np.array(goals)
        vectorised = env.compute_reward(ag, g, {})
        assert vectorised.shape == (len(ags),)
        for i in range(len(ags)):
            single = env.compute_reward(ag[i], g[i], {})
            assert single == vectorised[i]
            if rewards[i] is not None:
                assert vectorised[i] == rewards[i], (env_id, i)
        relabelled = np.array([r is None for r in rewards])
        assert (vectorised[relabelled] == 0).any() and (vectorised == -1).any()
        # Batched as HER buffers pass them: [batch, 1, 3] in, [batch, 1] out.
        assert env.compute_reward(ag[:8, None], g[:8, None], {}).shape == (8, 1)


@test
def the_vector_env_steps_the_copies_as_single_envs_would():
    venv = acssil.make_vec("acssil/PegTransfer-v0", 2)
    singles = [gym.make("acssil/PegTransfer-v0").unwrapped for _ in range(2)]
    obs, _ = venv.reset(seed=11)
    single_obs = [s.reset(seed=11 + i)[0] for i, s in enumerate(singles)]
    for t in range(60):  # past the end of the first episode: next-step autoreset
        for i in range(2):
            assert np.array_equal(obs["observation"][i], single_obs[i]["observation"]), (t, i)
        if t == 50:
            actions = np.zeros((2, 5), dtype=np.float32)
            single_obs = [s.reset()[0] for s in singles]
        else:
            actions = venv.expert_actions()
            single_obs = [s.step(actions[i])[0] for i, s in enumerate(singles)]
        obs, reward, terminated, truncated, info = venv.step(actions)
        assert truncated.tolist() == [t == 49] * 2 and not terminated.any()
    via_gym = gym.make_vec("acssil/NeedlePick-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert via_gym.reset(seed=1)[0]["observation"].shape == (3, 19)


@test
def bad_input_raises_with_the_command_lines_message():
    o = cli("eval", "--policy", "expert", "--task", "needle-poke", "--episodes", "1")
    try:
        acssil.AcssilEnv("needle-poke")
        raise AssertionError("an unknown task was accepted")
    except ValueError as e:
        assert str(e).startswith("unknown task 'needle-poke'") and str(e) in o.stderr, (str(e), o.stderr)
    env = gym.make("acssil/NeedlePick-v0").unwrapped
    env.reset(seed=1)
    for bad, message in [
        (np.zeros(3), "action has 3 values, but needle-pick takes 5"),
        (np.zeros((1, 5)), "action has shape (1, 5)"),
        (np.array([0, np.nan, 0, 0, 0]), "NaN"),
    ]:
        try:
            env.step(bad)
            raise AssertionError(f"{bad} was accepted")
        except ValueError as e:
            assert message in str(e), e
    with tempfile.TemporaryDirectory() as d:
        for name, data in [("garbage", b"not a tensor file"), ("policy", open(os.path.join(ROOT, "assets/policies/needle-pick.safetensors"), "rb").read())]:
            path = os.path.join(d, f"{name}.safetensors")
            open(path, "wb").write(data)
            try:
                acssil.load_demos(path, task="needle-pick")
                raise AssertionError(f"{name} was loaded as demos")
            except ValueError as e:
                o = cli("train", "--task", "needle-pick", "--demos", path, "--steps", "100", "--out", os.path.join(d, "run"))
                assert o.returncode == 2 and str(e) in o.stderr, (str(e), o.stderr)
    for n in (0, 10**9):
        try:
            acssil.make_vec("needle-pick", n)
            raise AssertionError(f"{n} envs were accepted")
        except ValueError as e:
            assert "outside 1..=4096" in str(e), e
    state_only = os.path.join(ROOT, "fuzz/seeds/demos/needle-regrasp-1-state-only.safetensors")
    demos = acssil.load_demos(state_only)
    assert demos["task"] == "needle-regrasp" and demos["observation"].shape == (1, 51, 35) and "action" not in demos
    try:
        acssil.load_demos(state_only, with_actions=True)
        raise AssertionError("actions from a state-only file")
    except ValueError as e:
        assert "state-only" in str(e)
    shipped = acssil.load_demos(os.path.join(ROOT, "assets/demos/needle-pick.safetensors"), with_actions=True)
    assert shipped["action"].shape == (100, 50, 5) and shipped["achieved_goal"].shape == (100, 51, 3)


if __name__ == "__main__":
    main()
