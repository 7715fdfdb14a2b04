"""acssil's four SurRoL-like surgical tasks as Gymnasium environments, simulated in Rust.

    import gymnasium as gym, acssil
    env = gym.make("acssil/NeedlePick-v0")
    obs, info = env.reset(seed=1)

Observations are dicts (``observation``, ``achieved_goal``, ``desired_goal``), actions lie in
[-1, 1], episodes are truncated after 50 steps and never terminate, ``info["is_success"]``
says whether the goal is reached, and ``env.unwrapped.compute_reward`` is vectorised for HER.
``env.reset(seed=s)`` is episode 0 of ``acssil eval --seed s`` (later seedless resets are its
episodes 1, 2, ...), so Python, the command line and the playground see the same episodes.
"""

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _acssil

__all__ = ["AcssilEnv", "AcssilVecEnv", "load_demos", "make_vec", "TASKS", "ENV_IDS"]

MAX_STEPS = _acssil.MAX_STEPS
TASKS = list(_acssil.TASKS)
#: Gymnasium id -> task name.
ENV_IDS = {
    "acssil/NeedlePick-v0": "needle-pick",
    "acssil/GauzeRetrieve-v0": "gauze-retrieve",
    "acssil/PegTransfer-v0": "peg-transfer",
    "acssil/NeedleRegrasp-v0": "needle-regrasp",
}


def _spaces(env):
    box = lambda n: spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)  # noqa: E731
    observation = spaces.Dict(
        {"observation": box(env.obs_dim), "achieved_goal": box(3), "desired_goal": box(3)}
    )
    action = spaces.Box(-1.0, 1.0, shape=(env.act_dim,), dtype=np.float32)
    return observation, action


def _obs(o, ag, g):
    return {"observation": o, "achieved_goal": ag, "desired_goal": g}


def _rewards(task, achieved_goal, desired_goal):
    ag = np.asarray(achieved_goal, dtype=np.float32)
    g = np.asarray(desired_goal, dtype=np.float32)
    if ag.shape != g.shape or ag.shape[-1:] != (3,):
        raise ValueError(f"achieved_goal {ag.shape} and desired_goal {g.shape} must have the same shape, ending in 3")
    flat = _acssil.compute_reward(task, np.ascontiguousarray(ag.reshape(-1, 3)), np.ascontiguousarray(g.reshape(-1, 3)))
    return flat.reshape(ag.shape[:-1])


class AcssilEnv(gym.Env):
    """One acssil task (``needle-pick``, ``gauze-retrieve``, ``peg-transfer``, ``needle-regrasp``)."""

    metadata = {"render_modes": []}

    def __init__(self, task="needle-pick", render_mode=None):
        self._env = _acssil.Env(task)
        self.task = self._env.task
        self.observation_space, self.action_space = _spaces(self._env)
        self.render_mode = render_mode
        self._seeded = False

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None and not self._seeded:
            seed = int(self.np_random.integers(2**63))
        self._seeded = True
        o, ag, g = self._env.reset(seed)
        return _obs(o, ag, g), {"is_success": 0.0}

    def step(self, action):
        a = np.asarray(action, dtype=np.float32)
        if a.ndim != 1:  # a flat action of another length gets the env's own refusal
            raise ValueError(f"action has shape {a.shape}, but {self.task} takes {self.action_space.shape[0]} values")
        o, ag, g, reward, success, truncated = self._env.step(np.ascontiguousarray(a))
        return _obs(o, ag, g), float(reward), False, bool(truncated), {"is_success": float(success)}

    def compute_reward(self, achieved_goal, desired_goal, info):
        """0 where the achieved goal is within the task's tolerance of the desired one, else -1."""
        return _rewards(self.task, achieved_goal, desired_goal)

    def expert_action(self):
        """The scripted expert's action for the current state (the one that makes the demos)."""
        return self._env.expert_action()


class AcssilVecEnv(VectorEnv):
    """``num_envs`` copies of one task, stepped together in Rust (one thread per core, the GIL
    released). Autoreset is Gymnasium's next-step mode."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, task="needle-pick", num_envs=2):
        self._env = _acssil.VecEnv(task, num_envs)
        self.task = task
        self.num_envs = num_envs
        single = _acssil.Env(task)
        self.single_observation_space, self.single_action_space = _spaces(single)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._seeded = False
        # These tasks never terminate: one read-only array serves every step.
        self._never_terminated = np.zeros(num_envs, dtype=bool)
        self._never_terminated.flags.writeable = False

    def reset(self, *, seed=None, options=None):
        if seed is None and not self._seeded:
            seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)
        self._seeded = True
        if seed is not None:
            seeds = list(seed) if isinstance(seed, (list, tuple)) else [seed + i for i in range(self.num_envs)]
        else:
            seeds = None
        o, ag, g, _, success, _ = self._env.reset(seeds)
        return _obs(o, ag, g), {"is_success": success}

    def step(self, actions):
        o, ag, g, reward, success, truncated = self._env.step(np.asarray(actions, dtype=np.float32))
        return _obs(o, ag, g), reward, self._never_terminated, truncated, {"is_success": success}

    def compute_reward(self, achieved_goal, desired_goal, info):
        return _rewards(self.task, achieved_goal, desired_goal)

    def expert_actions(self):
        return self._env.expert_actions()


def make_vec(task="needle-pick", num_envs=2):
    """``num_envs`` copies of ``task`` (a task name or a Gymnasium id), stepped together in Rust."""
    return AcssilVecEnv(ENV_IDS.get(task, task), num_envs)


def load_demos(path, task=None, with_actions=False):
    """A demo file as numpy arrays (``observation`` [E, 51, O], ``achieved_goal`` and
    ``desired_goal`` [E, 51, 3], with ``with_actions`` also ``action`` [E, 50, A]), read and
    refused by the same loader as the command line. ``task`` defaults to the file's."""
    return _acssil.load_demos(str(path), task, with_actions)


def _vector_entry_point(task):
    return lambda num_envs=2, **_: AcssilVecEnv(task, num_envs)


for _id, _task in ENV_IDS.items():
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point=AcssilEnv,
            vector_entry_point=_vector_entry_point(_task),
            kwargs={"task": _task},
            max_episode_steps=MAX_STEPS,
        )
