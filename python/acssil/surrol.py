"""A drop-in for SurRoL: the four tasks under SurRoL's own ids, with classic gym's API.

Code written for SurRoL (the DEX code, SurRoL's examples and their forks) changes one line::

    import gym
    import acssil.surrol  # in place of: import surrol.gym
    env = gym.make("NeedlePick-v0")  # GauzeRetrieve-v0, PegTransfer-v0, NeedleRegrasp-v0
    obs = env.reset()
    obs, reward, done, info = env.step(env.action_space.sample())

The API is gym 0.15-0.21's, as SurRoL's tasks have it: dict observations, a 4-tuple ``step``
whose ``done`` comes from gym's ``TimeLimit`` at 50 steps, ``info["is_success"]``,
``env._max_episode_steps``, ``env.compute_reward(achieved_goal, desired_goal, info)``
vectorised over leading dimensions, ``env.get_oracle_action(obs)`` (the scripted expert, for
SurRoL's ``data_generation.py``), ``env.seed(s)`` and ``env.render("rgb_array")``.

Seeding: ``env.seed(s)`` then ``reset()`` is episode 0 of ``acssil eval --seed s``, and the
resets after it are its episodes 1, 2, ... An env never seeded draws each episode, and
``action_space.sample()`` its actions, from the global ``np.random``, as SurRoL's tasks draw
their initial states: a program that calls ``np.random.seed`` (the DEX code does) runs the same
episodes every time.

Rendering: ``render("rgb_array")`` is a 480 x 640 x 3 ``uint8`` frame, SurRoL's size, but a
schematic, not SurRoL's camera: the workspace seen from above (left) and from the side (right),
with each arm's wrist (blue; PSM2 orange), the achieved goal (red) and the desired goal
(green) as squares, and the table top in the side view.

``python -m acssil.surrol export-demos IN [--out DIR]`` writes a demo file with actions in
SurRoL's npz layout under SurRoL's name (``data_<Env>_random_<N>.npz``), which the DEX code
and SurRoL's loaders read unchanged. ``python -m acssil.surrol import-policy CKPT --task T --out
FILE`` goes the other way for policies: a DEX-code checkpoint trained on SurRoL becomes our
``policy.safetensors`` (no torch needed).

``reset_to(env, start)`` starts an episode from a given start, such as one recorded in SurRoL
by ``scripts/fidelity/record_surrol.py``, so both simulators can run the same episode.
"""

import argparse
import os
import sys

import numpy as np

from . import ENV_IDS, MAX_STEPS, _acssil, _rewards, load_demos

try:
    import gym
    from gym import spaces
except ImportError as e:  # gymnasium is not gym: SurRoL's code needs classic gym itself
    raise ImportError(
        "acssil.surrol registers the tasks with classic gym (0.15-0.21, the API SurRoL and the "
        "DEX code use), which is not installed: pip install 'gym==0.15.6' "
        "(or pip install 'acssil[surrol]'). For Gymnasium, use plain `import acssil`."
    ) from e

__all__ = ["SurrolEnv", "SURROL_IDS", "export_demos", "import_policy", "reset_to", "surrol_file_name"]

#: SurRoL's gym id -> task name.
SURROL_IDS = {surrol_id.split("/", 1)[1]: task for surrol_id, task in ENV_IDS.items()}
_TASK_IDS = {task: surrol_id for surrol_id, task in SURROL_IDS.items()}

RENDER_HEIGHT, RENDER_WIDTH = 480, 640  # SurRoL's surrol_env.py


class _GlobalRandomBox(spaces.Box):
    """A Box whose ``sample()`` draws from the global ``np.random`` until the space itself is
    seeded, so that a program seeded by ``np.random.seed`` samples the same random actions on
    every run (gym's own Box seeds itself from the OS)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._seeded = False

    def seed(self, seed=None):
        self._seeded = True
        return super().seed(seed)

    def sample(self):
        if self._seeded:
            return super().sample()
        return np.random.uniform(self.low, self.high, self.shape).astype(self.dtype)


def _box(n):
    return spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)


class SurrolEnv(gym.Env):
    """One acssil task behind SurRoL's classic-gym interface. ``gym.make(<SurRoL id>)`` wraps
    it in ``TimeLimit(50)``, which supplies ``done`` and ``_max_episode_steps``."""

    metadata = {"render.modes": ["human", "rgb_array"]}
    reward_range = (-1.0, 0.0)

    def __init__(self, task="needle-pick", render_mode=None, scene_version=4):
        # render_mode is accepted for SurRoL's signature; there is no GUI ("human" draws nothing).
        # scene_version: 4, or 5 (SurRoL's servoed tool; docs/scenes.md).
        self._env = _acssil.Env(SURROL_IDS.get(task, task), scene_version)  # a task name or a SurRoL id
        self.task = self._env.task
        self.observation_space = spaces.Dict(
            {"desired_goal": _box(3), "achieved_goal": _box(3), "observation": _box(self._env.obs_dim)}
        )
        self.action_space = _GlobalRandomBox(-1.0, 1.0, shape=(self._env.act_dim,), dtype=np.float32)
        self._seed = None  # the seed the next reset starts its episodes from
        self._seeded = False  # episodes follow one seed's sequence (env.seed was called)
        self._last = None

    def seed(self, seed=None):
        """``seed(s)``: the next reset is episode 0 of ``acssil eval --seed s``; ``seed(None)``
        goes back to drawing each episode from the global ``np.random``."""
        if seed is None:
            self._seeded, self._seed = False, None
            return [None]
        seed = int(seed)
        if not 0 <= seed < 2**64:
            raise ValueError(f"seed {seed} is outside 0..2**64")
        self._seeded, self._seed = True, seed
        return [seed]

    def reset(self):
        if not self._seeded:
            seed = int(np.random.randint(0, 2**63 - 1, dtype=np.int64))
        else:
            seed, self._seed = self._seed, None  # None: the next episode of the same sequence
        o, ag, g = self._env.reset(seed)
        self._last = (o, ag, g)
        return {"observation": o, "achieved_goal": ag, "desired_goal": g}

    def reset_to(self, start):
        """Starts an episode from a given start (SurRoL's, recorded by
        ``scripts/fidelity/record_surrol.py``, or one of ours from ``start()``): a dict with
        ``objects`` [N, 7] (each dynamic object's URDF-frame position and x, y, z, w rotation,
        in build order; PegTransfer's four blocks by peg), ``target`` (which object the task is
        about), ``goal`` [3] and ``arms`` [arms, 5] (wrist x, y, z, the yaw or pitch the action
        drives, jaw). A start the scene cannot hold (another task's, an object inside a
        support, NaN, a wrist out of reach) raises ValueError and keeps the current episode."""
        try:
            objects = np.ascontiguousarray(np.asarray(start["objects"], dtype=np.float32).reshape(-1, 7))
            arms = np.ascontiguousarray(np.asarray(start["arms"], dtype=np.float32).reshape(-1, 5))
            goal = np.ascontiguousarray(np.asarray(start["goal"], dtype=np.float32).reshape(-1))
            target = int(start["target"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"a start is a dict of objects [N, 7], target, goal [3] and arms [arms, 5]: {e}") from None
        if target < 0:
            raise ValueError(f"target {target} is not an object index")
        o, ag, g = self._env.reset_from(objects, target, goal, arms)
        self._last = (o, ag, g)
        return {"observation": o, "achieved_goal": ag, "desired_goal": g}

    def start(self):
        """The current episode's start, as ``reset_to`` takes it."""
        return self._env.start()

    def step(self, action):
        a = np.asarray(action, dtype=np.float32)
        if a.ndim > 1 and a.shape[-1] == 1:  # SurRoL squeezes a trailing axis
            a = a.squeeze(axis=-1)
        if a.ndim != 1:
            raise ValueError(f"action has shape {np.shape(action)}, but {self.task} takes {self.action_space.shape[0]} values")
        o, ag, g, reward, success, _ = self._env.step(np.ascontiguousarray(a))
        self._last = (o, ag, g)
        obs = {"observation": o, "achieved_goal": ag, "desired_goal": g}
        return obs, float(reward), False, {"is_success": float(success)}

    def compute_reward(self, achieved_goal, desired_goal, info):
        """0 where the achieved goal is within the task's tolerance of the desired one, else -1,
        over any leading dimensions (HER's relabelled batches)."""
        return _rewards(self.task, achieved_goal, desired_goal)

    def get_oracle_action(self, obs=None):
        """The scripted expert's action for the current state (SurRoL's oracle takes the
        observation; ours reads the scene, so ``obs`` is only accepted)."""
        return self._env.expert_action()

    def render(self, mode="rgb_array"):
        if mode == "human":
            return np.array([])
        if mode != "rgb_array":
            raise ValueError(f"render mode {mode!r}: this env renders 'rgb_array' (and 'human', which draws nothing)")
        if self._last is None:
            raise ValueError("reset the env before rendering it")
        return _schematic(self.task, *self._last)

    def close(self):
        pass


# The schematic's window onto SurRoL's scaled world: both arms' workspaces and the table top.
_VIEW_X, _VIEW_Y, _VIEW_Z = (2.3, 3.2), (-0.45, 0.45), (3.3, 3.9)
_TABLE_TOP, _TABLE = 3.3755, (200, 185, 160)
_WRIST, _WRIST2, _ACHIEVED, _GOAL = (60, 110, 230), (230, 140, 40), (220, 40, 40), (40, 180, 60)


def _schematic(task, observation, achieved_goal, desired_goal):
    frame = np.full((RENDER_HEIGHT, RENDER_WIDTH, 3), 235, dtype=np.uint8)
    half = RENDER_WIDTH // 2
    frame[:, half - 1 : half + 1] = 120
    table = int((1.0 - (_TABLE_TOP - _VIEW_Z[0]) / (_VIEW_Z[1] - _VIEW_Z[0])) * (RENDER_HEIGHT - 1))
    frame[table:, half + 1 :] = _TABLE  # the side view's table, top at SurRoL's z
    points = [(observation[0:3], _WRIST), (desired_goal, _GOAL), (achieved_goal, _ACHIEVED)]
    if task == "needle-regrasp":  # PSM2's wrist follows PSM1's 7 values
        points.insert(1, (observation[7:10], _WRIST2))
    for (x, y, z), colour in points:
        col = (x - _VIEW_X[0]) / (_VIEW_X[1] - _VIEW_X[0])
        for left, across, (lo, hi) in ((0, y, _VIEW_Y), (half, z, _VIEW_Z)):
            row = 1.0 - (across - lo) / (hi - lo)
            r, c = int(row * (RENDER_HEIGHT - 1)), left + int(col * (half - 1))
            if 0 <= r < RENDER_HEIGHT and left <= c < left + half:
                frame[max(r - 4, 0) : r + 5, max(c - 4, left) : min(c + 5, left + half)] = colour
    return frame


def reset_to(env, start):
    """``env.reset()`` from a given start (see ``SurrolEnv.reset_to``), through gym's wrappers:
    ``TimeLimit`` restarts its 50-step count as on a reset."""
    inner = env
    while hasattr(inner, "env"):
        if hasattr(inner, "_elapsed_steps"):
            inner._elapsed_steps = 0
        inner = inner.env
    return inner.reset_to(start)


def surrol_file_name(task, episodes):
    """SurRoL's demo file name, ``data_<Env>_random_<N>.npz``, as the DEX code looks it up."""
    return f"data_{_TASK_IDS[task]}_random_{episodes}.npz"


def export_demos(path, out=".", task=None):
    """Writes the demo file at ``path`` (with actions) in SurRoL's npz layout: ``acs`` (E, 50,
    A), ``obs`` (E, 51) observation dicts, ``info`` (E, 50) info dicts with ``is_success``.
    ``out`` is a folder (the file gets SurRoL's name) or a path ending in ``.npz``. Returns the
    path written. A state-only file is refused (SurRoL's files carry actions)."""
    try:
        demos = load_demos(path, task=task, with_actions=True)
    except ValueError as e:
        if "state-only" in str(e):
            raise ValueError(
                f"{e}: SurRoL's npz layout holds the recorded actions (acs), so a state-only "
                "demo file cannot be exported to it; export a file written without --state-only"
            ) from None
        raise
    task = demos["task"]
    o, ag, g, acs = demos["observation"], demos["achieved_goal"], demos["desired_goal"], demos["action"]
    episodes, steps = acs.shape[:2]
    success = _rewards(task, ag[:, 1:], g[:, 1:]) == 0.0  # the env's rule at each step's outcome
    obs = np.empty((episodes, steps + 1), dtype=object)
    info = np.empty((episodes, steps), dtype=object)
    for e in range(episodes):
        for t in range(steps + 1):
            obs[e, t] = {"observation": o[e, t].copy(), "achieved_goal": ag[e, t].copy(), "desired_goal": g[e, t].copy()}
        for t in range(steps):
            info[e, t] = {"is_success": float(success[e, t])}
        info[e, steps - 1]["TimeLimit.truncated"] = True  # gym's TimeLimit, as in SurRoL's files
    target = out if str(out).endswith(".npz") else os.path.join(out, surrol_file_name(task, episodes))
    parent = os.path.dirname(target)
    if parent:
        os.makedirs(parent, exist_ok=True)
    np.savez_compressed(target, acs=acs, obs=obs, info=info)
    return target


def _registered(env_id):
    registry = gym.envs.registry
    specs = getattr(registry, "env_specs", registry)  # gym <= 0.21 keeps a dict in env_specs
    return specs.get(env_id)


for _id, _task in SURROL_IDS.items():
    _spec = _registered(_id)
    if _spec is None:
        gym.envs.registration.register(
            id=_id, entry_point=SurrolEnv, kwargs={"task": _task}, max_episode_steps=MAX_STEPS
        )
    elif getattr(_spec, "entry_point", None) is not SurrolEnv:
        raise ImportError(
            f"{_id} is already registered with gym (by surrol.gym?): import acssil.surrol in "
            "place of surrol.gym, not beside it"
        )


def import_policy(checkpoint, task, out, method="surrol-dex-code", seed=0):
    """Converts a DEX-code checkpoint (``weights_ep<N>.pth``: its deterministic actor and its
    ``o_norm`` / ``g_norm``) into our ``policy.safetensors`` at ``out``, so that a policy
    trained on SurRoL runs in ``acssil eval``, the playground and ``acssil.surrol``. Needs no
    torch: the checkpoint is read as data (``acssil.dex_checkpoint``). Returns the path."""
    from . import dex_checkpoint

    task = SURROL_IDS.get(task, task)
    if task not in _TASK_IDS:
        raise ValueError(f"unknown task {task!r}; tasks: {', '.join(sorted(_TASK_IDS))} or SurRoL's ids")
    layers, om, os_, gm, gs, steps = dex_checkpoint.actor_and_normalisers(dex_checkpoint.load(checkpoint))
    data = _acssil.policy_bytes(task, layers, om, os_, gm, gs, method, steps, int(seed))
    directory = os.path.dirname(os.path.abspath(out))
    os.makedirs(directory, exist_ok=True)
    tmp = out + ".tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, out)
    except OSError:
        if os.path.exists(tmp):  # a half-written file never takes the real name, nor stays
            os.remove(tmp)
        raise
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m acssil.surrol", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    export = commands.add_parser("export-demos", help="a demo file with actions in SurRoL's npz layout")
    export.add_argument("demos", help="an acssil demo file (acssil demos ..., without --state-only)")
    export.add_argument("--out", default=".", help="a folder (SurRoL's file name) or a .npz path (default: .)")
    export.add_argument("--task", help="the task the file must hold (default: the file's own)")
    imp = commands.add_parser("import-policy", help="a DEX-code checkpoint (SurRoL-trained) as our policy.safetensors")
    imp.add_argument("checkpoint", help="the DEX code's model/weights_ep<N>.pth")
    imp.add_argument("--task", required=True, help="the task it was trained on (ours or SurRoL's id)")
    imp.add_argument("--out", required=True, help="the policy.safetensors to write")
    imp.add_argument("--method", default="surrol-dex-code", help="the method named in the file's metadata")
    imp.add_argument("--seed", type=int, default=0, help="the training seed named in the file's metadata")
    args = parser.parse_args(argv)
    try:
        if args.command == "import-policy":
            print(import_policy(args.checkpoint, args.task, args.out, args.method, args.seed))
        else:
            print(export_demos(args.demos, args.out, args.task))
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
