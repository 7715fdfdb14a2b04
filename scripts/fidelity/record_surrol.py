"""Records SurRoL rollouts as data for `acssil fidelity`: per episode the start state (every
dynamic object's URDF-frame pose, the goal, each tool's wrist, angle and jaw), the actions, the
observations after reset and after every step, which arm holds the object (SurRoL's weld,
`_contact_constraint`) and the success flag.

Runs in a SurRoL venv (gym 0.15.6, pybullet, numpy, safetensors; SurRoL from a checkout outside
this repository, `pip install -e SurRoL --no-deps`); it imports nothing of acssil's, so the
project never needs SurRoL. One file per task and kind of sequence:

    python scripts/fidelity/record_surrol.py needle-pick --kinds all --episodes 50 \\
        --out results/reference/fidelity

Kinds: oracle-0, oracle-0.1, oracle-0.3 (SurRoL's oracle plus Gaussian action noise of that
std, clipped), random (uniform actions), the probes (press, push, off-centre, carry; in
NeedleRegrasp collide, carry and handover-lead0/2/4), and policy:<name>=<file> (one of our
policy.safetensors files, or an imported SurRoL one, run closed loop by a numpy forward pass).
Episode e of every kind starts from `np.random.seed(seed0 + e)`, so the kinds share starts.
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

FORMAT, FORMAT_VERSION = "acssil-surrol-record", "1"
IDS = {"needle-pick": "NeedlePick-v0", "gauze-retrieve": "GauzeRetrieve-v0",
       "peg-transfer": "PegTransfer-v0", "needle-regrasp": "NeedleRegrasp-v0"}
SINGLE_ARM_PROBES = ["probe-press", "probe-push", "probe-offcentre", "probe-carry"]
BIMANUAL_PROBES = ["probe-collide", "probe-carry", "probe-handover-lead0", "probe-handover-lead2",
                   "probe-handover-lead4"]
STEPS = 50
SCALING = 5.0
# The wrist above the grasp point when the oracle closes (SurRoL's -0.0007 + 0.0102 m real).
GRASP_HEIGHT = (-0.0007 + 0.0102) * SCALING


def kinds_for(task):
    probes = BIMANUAL_PROBES if task == "needle-regrasp" else SINGLE_ARM_PROBES
    return ["oracle-0", "oracle-0.1", "oracle-0.3", "random"] + probes


def link_frame_pose(p, body):
    """The URDF link frame of a body's base: pybullet reports the inertial frame."""
    pos, orn = p.getBasePositionAndOrientation(body)
    local_pos, local_orn = p.getDynamicsInfo(body, -1)[3:5]
    inv_pos, inv_orn = p.invertTransform(local_pos, local_orn)
    pos, orn = p.multiplyTransforms(pos, orn, inv_pos, inv_orn)
    return list(pos) + list(orn)


def start_state(p, env, task, obs):
    o = obs["observation"]
    if task == "peg-transfer":
        objects = [int(b) for b in env.obj_ids["rigid"][-4:]]  # in build order, by peg
    else:
        objects = [int(env.obj_id)]
    target = objects.index(int(env.obj_id))
    if task == "needle-regrasp":  # pitch mode: the action drives pitch
        arms = [list(o[0:3]) + [o[4], o[6]], list(o[7:10]) + [o[11], o[13]]]
    else:
        arms = [list(o[0:3]) + [o[5], o[6]]]
    return [link_frame_pose(p, b) for b in objects], target, list(env.goal), arms


def held_by(env):
    return int(env._activated) if env._contact_constraint is not None else -1


def policy_actor(path):
    from safetensors.numpy import load_file

    t = load_file(path)
    n = len([k for k in t if k.startswith("actor.layers.") and k.endswith(".weight")])

    def act(obs):
        norm = lambda x, k: np.clip((np.clip(x, -200, 200) - t[k + ".mean"]) / t[k + ".std"], -5, 5)
        x = np.concatenate([norm(obs["observation"], "obs_norm"), norm(obs["desired_goal"], "goal_norm")])
        x = x.astype(np.float32)
        for i in range(n):
            x = t[f"actor.layers.{i}.weight"] @ x + t[f"actor.layers.{i}.bias"]
            x = np.maximum(x, 0) if i < n - 1 else np.tanh(x)
        return x

    return act


def toward(current, target, speed=1.0):
    """A position action toward target at full speed (1 unit = 1 cm real = 0.05 sim)."""
    d = (np.asarray(target) - np.asarray(current)) / (0.01 * SCALING)
    m = np.abs(d).max()
    return d / m * min(m, speed) if m > 0 else d


class Controller:
    """One kind of sequence for one episode: called with the observation, returns an action."""

    def __init__(self, env, task, kind, rng):
        self.env, self.task, self.kind, self.rng = env, task, kind, rng
        self.t = 0
        self.phase_t = 0
        self.phase = 0
        o = env._get_obs()["observation"]
        self.o0 = o.copy()
        self.direction = rng.uniform(-np.pi, np.pi)
        if kind == "probe-offcentre" and task != "needle-regrasp":
            # Shift the oracle's approach and grasp waypoints sideways by 2-4 mm real.
            r = rng.uniform(0.002, 0.004) * SCALING
            for w in env._waypoints[:3]:
                if w is not None:
                    w[0] += r * np.cos(self.direction)
                    w[1] += r * np.sin(self.direction)
        self.policy = None
        self.handover_lead = None
        self.psm2_closed_at = None
        if kind.startswith("probe-handover-lead"):
            self.handover_lead = int(kind[len("probe-handover-lead"):])

    def oracle(self, obs):
        return np.asarray(self.env.get_oracle_action(obs), dtype=np.float64)

    def __call__(self, obs):
        a = self._act(obs)
        self.t += 1
        return np.clip(np.asarray(a, dtype=np.float64), -1, 1).astype(np.float32)

    def _next_phase(self):
        self.phase += 1
        self.phase_t = 0

    def _act(self, obs):
        kind, o = self.kind, obs["observation"]
        n = self.env.action_size
        if kind.startswith("oracle-"):
            eps = float(kind.split("-", 1)[1])
            return self.oracle(obs) + eps * self.rng.standard_normal(n)
        if kind == "random":
            return self.rng.uniform(-1, 1, n)
        if kind.startswith("policy:"):
            return self.policy(obs)
        self.phase_t += 1
        if self.task == "needle-regrasp":
            return self._bimanual_probe(obs)
        obj = o[7:10]
        a = np.zeros(5)
        if kind == "probe-press":
            # Beside the object on its support, then straight down open, close, back up.
            side = obj + 0.12 * np.array([np.cos(self.direction), np.sin(self.direction), 0.0])
            if self.phase == 0:
                a[:3] = toward(o[:3], [side[0], side[1], o[2]])
                a[4] = 1
                if np.abs(a[:2]).max() < 0.05 or self.phase_t > 12:
                    self._next_phase()
            elif self.phase == 1:
                a[2], a[4] = -1, 1
                if self.phase_t >= 12:
                    self._next_phase()
            elif self.phase == 2:
                a[4] = -1
                if self.phase_t >= 4:
                    self._next_phase()
            else:
                a[2], a[4] = (1 if self.phase_t <= 8 else 0), -1
            return a
        if kind == "probe-push":
            # Open, level with the object 2.5 cm real to one side, then sweep through it.
            d = np.array([np.cos(self.direction), np.sin(self.direction), 0.0])
            z = obj[2] + GRASP_HEIGHT
            if self.phase == 0:
                a[:3] = toward(o[:3], [obj[0] - 0.125 * d[0], obj[1] - 0.125 * d[1], z + 0.05])
                a[4] = 1
                if np.abs(a[:3]).max() < 0.05 or self.phase_t > 15:
                    self._next_phase()
            elif self.phase == 1:
                a[:3] = toward(o[:3], [o[0], o[1], z])
                a[4] = 1
                if abs(a[2]) < 0.05 or self.phase_t > 6:
                    self._next_phase()
            elif self.phase == 2:
                a[:3] = d * (1.0 if self.phase_t <= 8 else 0.0)
                a[4] = 1
                if self.phase_t >= 10:
                    self._next_phase()
            else:
                a[2], a[4] = 1 if self.phase_t <= 5 else 0, 1
            return a
        if kind == "probe-offcentre":
            return self.oracle(obs)
        if kind == "probe-carry":
            # The oracle until the weld forms, two more steps, then a full-speed lateral carry.
            if self.phase == 0:
                if held_by(self.env) >= 0:
                    self._next_phase()
                else:
                    return self.oracle(obs)
            if self.phase == 1:
                a[4] = -1
                if self.phase_t >= 2:
                    self._next_phase()
                return a
            a[0], a[1] = np.cos(self.direction), np.sin(self.direction)
            a[4] = -1
            if self.phase_t > 10:
                a[:2] = 0
            return a
        raise ValueError(f"unknown kind {kind}")

    def _bimanual_probe(self, obs):
        kind, o = self.kind, obs["observation"]
        if kind == "probe-collide":
            # SurRoL's oracle brings the needle to the middle (its first waypoint), then PSM2,
            # open, goes at full speed through the needle PSM1 holds: to link 4, the hand-over
            # point, and 2 cm real beyond it. (The wrists themselves cannot meet: the
            # workspaces are 14 mm real apart in y after SurRoL's margins.)
            if self.phase == 0:
                a = self.oracle(obs)
                if self.env._waypoints[0] is None or self.t >= 20:
                    self._next_phase()
                    link4 = o[23:26]
                    d = link4 - o[7:10]
                    self.collide_target = link4 + 0.1 * d / max(np.linalg.norm(d), 1e-9)
                return a
            a = np.zeros(10)
            a[4], a[9] = -1, 1
            if self.phase_t <= 15:
                a[5:8] = toward(o[7:10], self.collide_target)
            return a
        if kind == "probe-carry":
            # PSM1 carries the needle at full speed, out and back.
            a = np.zeros(10)
            a[4], a[9] = -1, 1
            d = np.array([np.cos(self.direction), np.sin(self.direction), 0.3 * np.sin(2 * self.direction)])
            if self.t < 8:
                a[0:3] = d
            elif self.t < 16:
                a[0:3] = -d
            return a
        # A hand-over: SurRoL's oracle, with PSM1's jaw opening `lead` steps after PSM2's closes.
        a = self.oracle(obs)
        if self.psm2_closed_at is None and a[9] < 0:
            self.psm2_closed_at = self.t
        if self.psm2_closed_at is None or self.t < self.psm2_closed_at + self.handover_lead:
            a[4] = -abs(a[4]) if a[4] != 0 else -0.8
        else:
            a[4] = abs(a[4]) if a[4] != 0 else 0.8
        return a


def record(task, kind, episodes, seed0, policy_path=None):
    import gym
    import pybullet as p
    import surrol.gym  # noqa: F401  (registers SurRoL's tasks)

    env = gym.make(IDS[task])
    raw = env.unwrapped
    out = {k: [] for k in ["seed", "objects", "target", "goal", "arms", "actions", "obs", "achieved",
                           "desired", "held", "success"]}
    policy = policy_actor(policy_path) if policy_path else None
    t0 = time.time()
    for e in range(episodes):
        seed = seed0 + e
        np.random.seed(seed)
        env.seed(seed)
        obs = env.reset()
        objects, target, goal, arms = start_state(p, raw, task, obs)
        rng = np.random.RandomState(10_000 + seed)  # the sequence's own draws, not the task's
        ctl = Controller(raw, task, kind, rng)
        ctl.policy = policy
        obs_l, ach_l, des_l = [obs["observation"]], [obs["achieved_goal"]], [obs["desired_goal"]]
        held_l, succ_l, act_l = [held_by(raw)], [0.0], []
        for _ in range(STEPS):
            a = ctl(obs)
            obs, _, _, info = env.step(a)
            act_l.append(a)
            obs_l.append(obs["observation"])
            ach_l.append(obs["achieved_goal"])
            des_l.append(obs["desired_goal"])
            held_l.append(held_by(raw))
            succ_l.append(float(info["is_success"]))
        out["seed"].append(seed)
        out["objects"].append(objects)
        out["target"].append(target)
        out["goal"].append(goal)
        out["arms"].append(arms)
        out["actions"].append(act_l)
        out["obs"].append(obs_l)
        out["achieved"].append(ach_l)
        out["desired"].append(des_l)
        out["held"].append(held_l)
        out["success"].append(succ_l)
    env.close()
    return {k: np.asarray(v, dtype=np.float32) for k, v in out.items()}, time.time() - t0


def provenance():
    import pybullet as p  # noqa: F401
    import surrol

    root = os.path.dirname(os.path.abspath(list(surrol.__path__)[0]))  # a namespace package
    try:
        commit = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True,
                                check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = os.environ.get("SURROL_COMMIT", "unknown")
    import importlib.metadata as md

    return {"surrol_commit": commit, "pybullet": md.version("pybullet"), "gym": md.version("gym"),
            "numpy": md.version("numpy")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("task", choices=sorted(IDS))
    ap.add_argument("--kinds", default="all", help="comma-separated kinds, or 'all' (see above)")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--out", default="results/reference/fidelity")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    kinds = kinds_for(args.task) if args.kinds == "all" else args.kinds.split(",")
    from safetensors.numpy import save_file

    prov = provenance()
    os.makedirs(os.path.join(args.out, args.task), exist_ok=True)
    for kind in kinds:
        policy_path = None
        name = kind
        if kind.startswith("policy:"):
            spec = kind[len("policy:"):]
            if "=" not in spec:
                ap.error(f"{kind}: a policy kind is policy:<name>=<file>")
            name, policy_path = spec.split("=", 1)
            name = "policy-" + name
        elif kind not in kinds_for(args.task):
            ap.error(f"unknown kind {kind} for {args.task}; kinds: {', '.join(kinds_for(args.task))}, policy:NAME=FILE")
        data, seconds = record(args.task, kind if not policy_path else "policy:", args.episodes, args.seed0,
                               policy_path)
        meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "task": args.task, "kind": name,
                "episodes": str(args.episodes), "seed0": str(args.seed0),
                "command": " ".join(["python", "scripts/fidelity/record_surrol.py"] + (argv or sys.argv[1:])),
                **prov}
        if policy_path:
            meta["policy"] = policy_path  # as given: relative to the repository root when run from it
        path = os.path.join(args.out, args.task, f"{name}.safetensors")
        save_file(data, path + ".tmp", metadata=meta)  # a half-written file never has the real name
        os.replace(path + ".tmp", path)
        print(json.dumps({"task": args.task, "kind": name, "episodes": args.episodes,
                          "success": float(data["success"][:, -1].mean()), "seconds": round(seconds, 1),
                          "file": path}), flush=True)


if __name__ == "__main__":
    main()
