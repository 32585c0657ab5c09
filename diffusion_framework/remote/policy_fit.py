"""What a policy reads and answers, as plain values both ends of a policy server compare before the arm moves.

``policy_contract(train_cfg)`` is the contract of a policy file's training config: its task, its
observations (``shape_meta.obs`` with each image's shape filled in from ``image_size``), the image size,
``n_obs_steps``, ``n_action_steps`` and the action shape. The robot side builds the one it expects from its
copy of the policy file (deploy.py's ``policy_path=`` or ``run_dir=``; only the config is read) and refuses
a server whose contract differs (`check_contract`), naming each key that does; once its env is built it
also refuses a contract the env cannot feed (`check_env_fits`: its cameras, their image size, the
arm's state, ACTION_DIM), for a local policy too.
"""
from __future__ import annotations

from typing import Any, Mapping


from diffusion_framework.common.plain import plain
from diffusion_framework.data.contract import ACTION_DIM
from diffusion_framework.data.obs import obs_specs

STATE_KEYS = ("robot_eef_pose", "robot_gripper_pwm")  # RobotEnv.get_obs's arm state (besides its cameras)
COMPARED = ("task", "obs", "image_size", "n_obs_steps", "n_action_steps", "action_shape")


class ContractError(ValueError):
    """A policy that does not fit the robot side: its message names each key that differs."""



def policy_contract(train_cfg: Any) -> dict[str, Any]:
    """The contract of a policy file's training config (its `policy` block, else its top level)."""
    cfg = plain(train_cfg)
    policy = cfg.get("policy") or {}
    shape_meta = policy.get("shape_meta") or cfg["task"]["shape_meta"]
    image_size = [int(v) for v in (policy.get("image_size") or cfg["task"]["image_size"])]
    obs = {}
    for name, spec in obs_specs(shape_meta).items():
        shape = [3, *image_size] if spec["type"] == "rgb" else spec["shape"]
        obs[name] = {"type": spec["type"], "keys": spec["keys"], "shape": None if shape is None else list(shape)}
    return {"task": str(cfg["task"]["name"]), "obs": obs, "image_size": image_size,
            "n_obs_steps": int(policy.get("n_obs_steps", cfg.get("n_obs_steps"))),
            "n_action_steps": int(policy.get("n_action_steps", cfg.get("n_action_steps"))),
            "action_shape": [int(v) for v in shape_meta["action"]["shape"]]}


def contract_differences(expected: Mapping[str, Any], served: Mapping[str, Any]) -> list[str]:
    """One line per key where `served` differs from `expected` ('obs.camera_1.shape: the robot side
    expects [3, 96, 96], the server's policy has [3, 16, 16]'); [] when they agree."""
    out = []
    for key in COMPARED:
        if key not in served:
            out.append(f"{key}: the server's contract lacks it (a server of another version?)")
        elif key == "obs" and isinstance(served["obs"], dict):
            want, have = expected["obs"], served["obs"]
            for name in sorted(set(want) | set(have)):
                if name not in have:
                    out.append(f"obs.{name}: the robot side expects it, the server's policy does not read it")
                elif name not in want:
                    out.append(f"obs.{name}: the server's policy reads it, the robot side has no such observation "
                               f"(it has {sorted(want)})")
                else:
                    out += [f"obs.{name}.{part}: the robot side expects {want[name].get(part)!r}, the server's "
                            f"policy has {have[name].get(part)!r}" for part in ("type", "keys", "shape")
                            if want[name].get(part) != (have[name] or {}).get(part)]
        elif served[key] != expected[key]:
            out.append(f"{key}: the robot side expects {expected[key]!r}, the server's policy has {served[key]!r}")
    return out


def check_contract(expected: Mapping[str, Any], served: Mapping[str, Any], where: str) -> None:
    """Refuse a served policy that differs from the expected one; `where` names the server."""
    differences = contract_differences(expected, served)
    if differences:
        raise ContractError(f"{where}: its policy does not fit this robot's ({len(differences)} difference"
                            f"{'s' if len(differences) > 1 else ''}): " + "; ".join(differences)
                            + ". Serve the policy the robot side names, or name the one served")


def check_env_fits(contract: Mapping[str, Any], env, where: str) -> None:
    """Refuse a policy `env` cannot feed: an image it has no camera for, images of another size than its
    cameras', a low-dim key that is not the arm's state, actions that are not ACTION_DIM wide."""
    problems = []
    cameras = sorted(env.cameras)
    size = list(env.task.image_size) if env.task is not None else None
    for name, spec in contract["obs"].items():
        if spec["type"] == "rgb" and name not in env.cameras:
            problems.append(f"obs.{name}: the policy reads this camera, the env has {cameras}")
        elif spec["type"] == "low_dim":
            problems += [f"obs.{name}.keys: {key!r} is not something the env observes ({list(STATE_KEYS)})"
                         for key in spec["keys"] if key not in STATE_KEYS]
    if size is not None and any(s["type"] == "rgb" for s in contract["obs"].values()) and \
            list(contract["image_size"]) != size:
        problems.append(f"image_size: the policy reads {list(contract['image_size'])}, the env's cameras give {size}")
    if list(contract["action_shape"]) != [ACTION_DIM]:
        problems.append(f"action_shape: the policy answers {list(contract['action_shape'])}, the arm takes "
                        f"[{ACTION_DIM}] (pose + gripper PWM)")
    if problems:
        raise ContractError(f"{where}: the env cannot run this policy: " + "; ".join(problems))
