"""The SurRoL drop-in (`import acssil.surrol`, classic gym 0.15.6): the loop SurRoL's users
write, seeded episodes bit for bit against `acssil eval --trace`, episodes drawn from the global
np.random, the npz export read back by numpy, and the refusals. Usage: test_surrol.py ACSSIL_BINARY"""
import json
import os
import subprocess
import sys
import tempfile

import gym
import numpy as np

import acssil
import acssil.surrol
from harness import ROOT, cli, main, test

SURROL_IDS = {"NeedlePick-v0": "needle-pick", "GauzeRetrieve-v0": "gauze-retrieve", "PegTransfer-v0": "peg-transfer", "NeedleRegrasp-v0": "needle-regrasp"}
DIMS = {"needle-pick": (19, 5), "gauze-retrieve": (19, 5), "peg-transfer": (19, 5), "needle-regrasp": (35, 10)}


def python(code):
    """Runs code in a fresh interpreter (an import that must fail, or a registry set up first)."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=os.path.dirname(__file__))


@test
def the_loop_surrol_users_write_runs_on_every_task():
    assert acssil.surrol.SURROL_IDS == SURROL_IDS
    for env_id, task in SURROL_IDS.items():
        env = gym.make(env_id)
        assert env._max_episode_steps == 50
        obs_dim, act_dim = DIMS[task]
        assert env.action_space.shape == (act_dim,) and env.observation_space["observation"].shape == (obs_dim,)
        assert env.seed(3) == [3]
        obs = env.reset()
        assert set(obs) == {"observation", "achieved_goal", "desired_goal"} and obs["observation"].shape == (obs_dim,)
        for t in range(env._max_episode_steps):
            action = env.action_space.sample()
            assert action in env.action_space
            frame = env.render("rgb_array")
            assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
            obs, reward, done, info = env.step(action)
            assert done == (t == 49), (env_id, t, done)
            assert info["is_success"] in (0.0, 1.0) and reward == info["is_success"] - 1.0
            assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        assert info["TimeLimit.truncated"]
        assert env.render("human").size == 0
        env.close()


@test
def seeded_episodes_with_the_oracle_equal_the_cli_trace_bit_for_bit():
    for env_id, task in SURROL_IDS.items():
        with tempfile.TemporaryDirectory() as d:
            trace = os.path.join(d, "trace.jsonl")
            o = cli("eval", "--policy", "expert", "--task", task, "--episodes", "2", "--seed", "7", "--trace", trace)
            assert o.returncode == 0, o.stderr
            rows = [json.loads(line) for line in open(trace)]
        env = gym.make(env_id)
        env.seed(7)
        for episode in (0, 1):  # the seeded reset, then the next one of the same sequence
            obs, success = env.reset(), 0.0
            for row in (r for r in rows if r["episode"] == episode):
                want = np.array(row["observation"], dtype=np.float32)
                assert np.array_equal(obs["observation"].view(np.uint32), want.view(np.uint32)), (task, episode, row["t"])
                assert np.array_equal(obs["desired_goal"], np.array(row["desired_goal"], dtype=np.float32))
                action = env.get_oracle_action(obs)
                assert np.array_equal(action, np.array(row["action"], dtype=np.float32)), (task, episode, row["t"])
                obs, reward, done, info = env.step(action)
                assert reward == row["reward"] and done == (row["t"] == 49)
                success = info["is_success"]
            assert success == 1.0, f"the oracle reaches {task}'s goal, episode {episode}"


def five_random_episodes(env_id, np_seed):
    """What a DEX-code run does with seed=np_seed: np.random.seed, then reset and sample."""
    np.random.seed(np_seed)
    env = gym.make(env_id)
    seen = []
    for _ in range(5):
        seen.append(env.reset()["observation"])
        for _ in range(50):
            seen.append(env.step(env.action_space.sample())[0]["observation"])
    return np.array(seen)


@test
def an_unseeded_env_draws_its_episodes_and_actions_from_the_global_np_random():
    for env_id in ("NeedlePick-v0", "NeedleRegrasp-v0"):
        first, again, other = (five_random_episodes(env_id, s) for s in (5, 5, 6))
        assert np.array_equal(first.view(np.uint32), again.view(np.uint32)), env_id
        assert not np.array_equal(first[0], other[0]), "another np.random seed, another first episode"
        starts = first[::51]
        assert len({s.tobytes() for s in starts}) == 5, "each reset is a new episode"
    # Seeding the action space itself gives it its own stream, as gym's spaces have.
    env = gym.make("NeedlePick-v0")
    env.action_space.seed(1)
    a = env.action_space.sample()
    env.action_space.seed(1)
    np.random.seed(0)
    assert np.array_equal(a, env.action_space.sample())
    # seed(None) goes back to the global stream.
    env.seed(4)
    seeded = env.reset()["observation"]
    env.seed(None)
    np.random.seed(4)
    assert not np.array_equal(seeded, env.reset()["observation"])


@test
def compute_reward_is_vectorised_as_surrols_and_agrees_with_the_gymnasium_env():
    for env_id, task in SURROL_IDS.items():
        env = gym.make(env_id)
        env.seed(2)
        ags, goals, rewards = [], [], []
        for _ in range(4):
            obs = env.reset()
            for _ in range(50):
                obs, reward, _, _ = env.step(env.get_oracle_action(obs))
                ags.append(obs["achieved_goal"]); goals.append(obs["desired_goal"]); rewards.append(reward)
        ag, g = np.array(ags), np.array(goals)
        rng = np.random.default_rng(0)
        relabelled = ag[rng.integers(0, len(ag), len(ag))]
        assert np.array_equal(env.compute_reward(ag, g, {}), np.array(rewards, dtype=np.float32))
        assert env.compute_reward(ag[:8, None], g[:8, None], {}).shape == (8, 1)
        gymnasium_env = acssil.AcssilEnv(task)
        mixed = env.compute_reward(ag, relabelled, {})
        assert np.array_equal(mixed, gymnasium_env.compute_reward(ag, relabelled, {}))
        assert (mixed == 0).any() and (mixed == -1).any()


@test
def exported_demos_are_surrols_npz_and_hold_exactly_our_values():
    for task, env_id in [("needle-pick", "NeedlePick-v0"), ("needle-regrasp", "NeedleRegrasp-v0")]:
        source = os.path.join(ROOT, "assets/demos", f"{task}.safetensors")
        ours = acssil.load_demos(source, with_actions=True)
        with tempfile.TemporaryDirectory() as d:
            o = subprocess.run([sys.executable, "-m", "acssil.surrol", "export-demos", source, "--out", d], capture_output=True, text=True)
            assert o.returncode == 0, o.stderr
            path = os.path.join(d, f"data_{env_id}_random_100.npz")
            assert o.stdout.strip() == path and os.listdir(d) == [os.path.basename(path)]
            demo = np.load(path, allow_pickle=True)
            assert sorted(demo.files) == ["acs", "info", "obs"]
            acs, obs, info = demo["acs"], demo["obs"], demo["info"]
        assert acs.shape == ours["action"].shape and np.array_equal(acs, ours["action"])
        assert obs.shape == (100, 51) and obs.dtype == object and info.shape == (100, 50) and info.dtype == object
        for key in ("observation", "achieved_goal", "desired_goal"):
            stacked = np.array([[step[key] for step in episode] for episode in obs])
            assert stacked.dtype == np.float32 and np.array_equal(stacked.view(np.uint32), ours[key].view(np.uint32)), key
        success = np.array([[step["is_success"] for step in episode] for episode in info])
        assert (success[:, -1] == 1.0).all(), "every demo succeeds at its final step"
        assert all(episode[-1]["TimeLimit.truncated"] and "TimeLimit.truncated" not in episode[0] for episode in info)
        want = acssil.AcssilEnv(task).compute_reward(ours["achieved_goal"][:, 1:], ours["desired_goal"][:, 1:], {}) + 1.0
        assert np.array_equal(success, want)
        # The DEX code's loader (rl_utils.init_buffer) reads it as it reads SurRoL's files.
        for e in (0, 99):
            episode = [obs[e][0]["observation"]] + [obs[e][i + 1]["observation"] for i in range(50)]
            assert np.array(episode).shape == (51, DIMS[task][0]) and acs[e][49].shape == (DIMS[task][1],)
    with tempfile.TemporaryDirectory() as d:
        target = os.path.join(d, "nested", "mine.npz")
        assert acssil.surrol.export_demos(os.path.join(ROOT, "fuzz/seeds/demos/needle-pick-1.safetensors"), target) == target
        assert np.load(target, allow_pickle=True)["acs"].shape == (1, 50, 5)


@test
def bad_input_is_refused_with_a_clear_message():
    state_only = os.path.join(ROOT, "fuzz/seeds/demos/needle-regrasp-1-state-only.safetensors")
    with tempfile.TemporaryDirectory() as d:
        o = subprocess.run([sys.executable, "-m", "acssil.surrol", "export-demos", state_only, "--out", d], capture_output=True, text=True)
        assert o.returncode == 2 and "state-only" in o.stderr and "SurRoL's npz layout holds the recorded actions" in o.stderr, o.stderr
        assert os.listdir(d) == [], "nothing is written for a refused file"
        garbage = os.path.join(d, "garbage.safetensors")
        open(garbage, "wb").write(b"not a tensor file")
        o = subprocess.run([sys.executable, "-m", "acssil.surrol", "export-demos", garbage], capture_output=True, text=True)
        assert o.returncode == 2 and o.stderr.startswith("error: ") and "Traceback" not in o.stderr, o.stderr
        o = subprocess.run([sys.executable, "-m", "acssil.surrol", "export-demos", os.path.join(d, "missing.safetensors")], capture_output=True, text=True)
        assert o.returncode == 2 and "Traceback" not in o.stderr, o.stderr
    env = gym.make("NeedlePick-v0")
    env.reset()
    for bad, message in [(np.zeros(3), "action has 3 values, but needle-pick takes 5"), (np.zeros((2, 5)), "action has shape (2, 5)"), (np.array([0, np.nan, 0, 0, 0]), "NaN")]:
        try:
            env.step(bad)
            raise AssertionError(f"{bad} was accepted")
        except ValueError as e:
            assert message in str(e), e
    assert env.step(np.zeros((5, 1)))[0]["observation"].shape == (19,), "SurRoL squeezes a trailing axis"
    try:
        env.render("img_array")
        raise AssertionError("an unknown render mode was accepted")
    except ValueError as e:
        assert "rgb_array" in str(e)
    # Without classic gym: the Gymnasium side still works, the drop-in says what to install.
    o = python("import sys; sys.modules['gym'] = None\nimport acssil, gymnasium\ngymnasium.make('acssil/NeedlePick-v0').reset(seed=1)\nimport acssil.surrol")
    assert o.returncode != 0 and "pip install 'gym==0.15.6'" in o.stderr and "ImportError" in o.stderr, o.stderr
    # Beside SurRoL's own registration: a clear refusal, not SurRoL's env under our name.
    o = python("import gym\ngym.envs.registration.register(id='NeedlePick-v0', entry_point='gym.envs.classic_control:CartPoleEnv')\nimport acssil.surrol")
    assert o.returncode != 0 and "in place of surrol.gym, not beside it" in o.stderr, o.stderr


@test
def an_episode_started_from_its_own_start_is_the_same_episode():
    for env_id, task in SURROL_IDS.items():
        env = gym.make(env_id)
        env.seed(11)
        first = env.reset()
        start = env.unwrapped.start()
        expert = [env.get_oracle_action(first)]
        trace = [env.step(expert[0])[0]["observation"]]
        for _ in range(20):
            expert.append(env.get_oracle_action(None))
            trace.append(env.step(expert[-1])[0]["observation"])
        again = acssil.surrol.reset_to(env, start)
        assert np.array_equal(again["observation"], first["observation"]), task
        for a, o in zip(expert, trace):
            assert np.array_equal(env.step(a)[0]["observation"], o), task
        # A start moved 1 cm real to one side starts there.
        moved = {k: np.array(v, dtype=np.float32) for k, v in start.items() if k != "target"}
        moved["target"] = start["target"]
        moved["goal"][0] += 0.05
        assert np.isclose(acssil.surrol.reset_to(env, moved)["desired_goal"][0], first["desired_goal"][0] + 0.05)
        _, _, done, _ = env.step(np.zeros(DIMS[task][1], np.float32))
        assert not done, "reset_to restarts the time limit"


@test
def scene_version_5_replays_its_own_start_and_unknown_versions_are_refused():
    # The servoed tool (docs/scenes.md, scene version 5) behind the same interface.
    env = acssil.surrol.SurrolEnv("needle-pick", scene_version=5)
    env.seed(3)
    first = env.reset()
    start = env.start()
    steps = [env.step(env.get_oracle_action(first))[0]["observation"] for _ in range(1)]
    again = env.reset_to(start)
    assert np.array_equal(again["observation"], first["observation"])
    assert np.array_equal(env.step(env.get_oracle_action(again))[0]["observation"], steps[0])
    assert env._env.scene_version == 5 and acssil.surrol.SurrolEnv("needle-pick")._env.scene_version == 4
    try:
        acssil.surrol.SurrolEnv("needle-pick", scene_version=3)
        raise AssertionError("scene version 3 was built")
    except ValueError as e:
        assert "scene version 3 cannot be built" in str(e), str(e)


@test
def a_start_the_scene_cannot_hold_is_refused_and_the_episode_kept():
    env = gym.make("NeedlePick-v0")
    env.seed(2)
    obs = env.reset()
    start = env.unwrapped.start()
    sunk = dict(start, objects=start["objects"] - np.array([0, 0, 0.05, 0, 0, 0, 0], np.float32))
    bad = [
        (sunk, "inside a fixed part of the scene"),
        (dict(start, goal=np.array([0, np.nan, 0], np.float32)), "not a finite number"),
        (dict(start, arms=np.zeros((2, 5), np.float32)), "has 1 arm(s), this start has 2"),
        (dict(start, objects=np.zeros((1, 6), np.float32)), "a start is a dict"),
        ({"goal": start["goal"]}, "a start is a dict"),
        (dict(start, target=3), "target object 3"),
    ]
    for s, message in bad:
        try:
            acssil.surrol.reset_to(env, s)
            raise AssertionError(f"{message}: accepted")
        except ValueError as e:
            assert message in str(e), (message, str(e))
    assert np.array_equal(env.unwrapped.start()["goal"], start["goal"])
    assert env.step(np.zeros(5, np.float32))[0]["observation"].shape == obs["observation"].shape


FIXTURE = os.path.join(ROOT, "tests", "fixtures", "dex-checkpoint")


def _forward(path, o, g):
    """Our policy file's action, by numpy, as the playground and acssil eval compute it."""
    from safetensors.numpy import load_file

    t = load_file(path)
    norm = lambda x, k: np.clip((np.clip(x, -200, 200) - t[k + ".mean"]) / t[k + ".std"], -5, 5)  # noqa: E731
    x = np.concatenate([norm(o, "obs_norm"), norm(g, "goal_norm")]).astype(np.float32)
    n = len([k for k in t if k.startswith("actor.layers.") and k.endswith(".weight")])
    for i in range(n):
        x = t[f"actor.layers.{i}.weight"] @ x + t[f"actor.layers.{i}.bias"]
        x = np.maximum(x, 0) if i < n - 1 else np.tanh(x)
    return x


@test
def a_dex_code_checkpoint_imports_without_torch_and_acts_as_torch_did():
    assert "torch" not in sys.modules
    expected = json.load(open(os.path.join(FIXTURE, "expected.json")))
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "policy.safetensors")
        o = subprocess.run([sys.executable, "-m", "acssil.surrol", "import-policy", os.path.join(FIXTURE, "weights_ep3.pth"),
                            "--task", "NeedlePick-v0", "--out", out, "--seed", "4"], capture_output=True, text=True)
        assert o.returncode == 0, o.stderr
        for case in expected["cases"]:
            ours = _forward(out, np.array(case["observation"], np.float32), np.array(case["desired_goal"], np.float32))
            assert np.allclose(ours, case["action"], atol=1e-5), (ours, case["action"])
        # The file is one acssil eval and the playground load: a policy of the task, 150 steps.
        r = cli("eval", "--policy", out, "--task", "needle-pick", "--episodes", "2", "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["episodes"] == 2
        wrong = cli("eval", "--policy", out, "--task", "peg-transfer", "--episodes", "1")
        assert wrong.returncode == 2 and "needle-pick" in wrong.stderr, wrong.stderr
    assert "torch" not in sys.modules, "importing a checkpoint loaded torch"


@test
def files_that_are_not_dex_code_checkpoints_are_refused_without_running_them():
    import pickle
    import zipfile

    from acssil.dex_checkpoint import DexCheckpointError, load

    with tempfile.TemporaryDirectory() as d:
        marker = os.path.join(d, "ran")

        class Evil:
            def __reduce__(self):
                return (os.system, (f"touch {marker}",))

        evil = os.path.join(d, "evil.pth")
        with zipfile.ZipFile(evil, "w") as z:
            z.writestr("archive/data.pkl", pickle.dumps({"state_dict": Evil()}))
        cases = [(evil, "os"), (os.path.join(FIXTURE, "expected.json"), "not a torch checkpoint")]
        empty = os.path.join(d, "empty.pth")
        with zipfile.ZipFile(empty, "w") as z:
            z.writestr("archive/version", "3")
        cases.append((empty, "one data.pkl"))
        for path, message in cases:
            try:
                load(path)
                raise AssertionError(f"{path} was read")
            except DexCheckpointError as e:
                assert message in str(e), (message, str(e))
        assert not os.path.exists(marker), "the checkpoint's pickle ran code"
        o = subprocess.run([sys.executable, "-m", "acssil.surrol", "import-policy", evil, "--task", "needle-pick", "--out",
                            os.path.join(d, "p.safetensors")], capture_output=True, text=True)
        assert o.returncode == 2 and o.stderr.startswith("error: ") and "Traceback" not in o.stderr, o.stderr
        # A needle-pick actor (19 + 3 inputs, 5 outputs) is not a needle-regrasp policy (35 + 3, 10).
        out = os.path.join(d, "p.safetensors")
        o = subprocess.run([sys.executable, "-m", "acssil.surrol", "import-policy", os.path.join(FIXTURE, "weights_ep3.pth"),
                            "--task", "needle-regrasp", "--out", out], capture_output=True, text=True)
        assert o.returncode == 2 and "shape" in o.stderr and "Traceback" not in o.stderr, o.stderr
        assert not os.path.exists(out)

if __name__ == "__main__":
    main()
