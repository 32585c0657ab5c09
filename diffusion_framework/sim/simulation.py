"""One MuJoCo simulation shared by the simulated robot, its cameras and the task."""
from __future__ import annotations

import importlib.util
import os

os.environ.setdefault("MUJOCO_GL", "osmesa")
if os.environ["MUJOCO_GL"] == "osmesa" and importlib.util.find_spec("triton") is not None:
    # libOSMesa and Triton (pulled in by torchvision/torch._dynamo) each bundle LLVM; importing
    # Triton after MuJoCo has loaded OSMesa segfaults the process, the other order is fine.
    import triton  # noqa: F401

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from diffusion_framework.common.rotation import quat_to_rotvec, quat_to_yaw, rotvec_to_quat, slerp, yaw_to_quat  # noqa: E402
from diffusion_framework.data.contract import CAMERA_KEYS  # noqa: E402
from diffusion_framework.sim.scene import FINGER_TRAVEL, SceneSpec, build_scene_xml  # noqa: E402

class Simulation:
    """Physics, the gripper's end-effector target interpolation, object poses and offscreen rendering.

    `render=False` builds no renderer at all (state-only mode for fast tests and experts).
    """

    def __init__(self, spec: SceneSpec, render: bool = True):
        self.spec = spec
        self.model = mujoco.MjModel.from_xml_string(build_scene_xml(spec))
        self.data = mujoco.MjData(self.model)
        self._renderer = mujoco.Renderer(self.model, *spec.image_size) if render else None
        self._mocap = self.model.body("eef_target").mocapid[0]
        self._gripper_qadr = self.model.joint("gripper_joint").qposadr[0]
        self._gripper_vadr = self.model.joint("gripper_joint").dofadr[0]
        self._finger_qadr = [self.model.joint(f"finger_{s}_joint").qposadr[0] for s in ("left", "right")]
        self._finger_act = [self.model.actuator(f"finger_{s}_act").id for s in ("left", "right")]
        self._objects = {o.name: o for o in spec.objects}
        self._obj_qadr = {o.name: self.model.joint(f"{o.name}_joint").qposadr[0] for o in spec.objects if not o.fixed}
        self.reset()

    # ---- time and stepping -------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    def step_until(self, t: float) -> None:
        """Advance physics to simulated time `t`, moving the mocap target along its interpolation."""
        dt = self.model.opt.timestep
        while self.data.time < t - 0.5 * dt:
            self._update_mocap(self.data.time + dt)
            mujoco.mj_step(self.model, self.data)

    def _update_mocap(self, t: float) -> None:
        t0, t1 = self._seg_t
        s = 1.0 if t1 <= t0 else float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0))
        self.data.mocap_pos[self._mocap] = self._seg_pos[0] + s * (self._seg_pos[1] - self._seg_pos[0])
        self.data.mocap_quat[self._mocap] = slerp(self._seg_quat[0], self._seg_quat[1], s)

    # ---- reset and objects --------------------------------------------------------------------
    def reset(self, object_poses: dict[str, tuple[np.ndarray, float]] | None = None, settle_s: float = 0.3) -> None:
        """Reset physics to t=0 with the gripper at home (open) and objects at `{name: (xyz, yaw)}`."""
        mujoco.mj_resetData(self.model, self.data)
        home = np.asarray(self.spec.home, float)
        self.data.qpos[self._gripper_qadr:self._gripper_qadr + 3] = home
        self.data.qpos[self._gripper_qadr + 3:self._gripper_qadr + 7] = [1, 0, 0, 0]
        for name, (pos, yaw) in (object_poses or {}).items():
            self.set_object_pose(name, pos, yaw)
        self.data.mocap_pos[self._mocap] = home
        self.data.mocap_quat[self._mocap] = [1, 0, 0, 0]
        self._seg_t = (0.0, 0.0)
        self._seg_pos = (home.copy(), home.copy())
        self._seg_quat = (np.array([1.0, 0, 0, 0]), np.array([1.0, 0, 0, 0]))
        self.set_finger_opening(FINGER_TRAVEL)
        self.data.qpos[self._finger_qadr] = FINGER_TRAVEL
        mujoco.mj_forward(self.model, self.data)
        self.step_until(settle_s)  # let objects come to rest
        self.data.time = 0.0

    def set_object_pose(self, name: str, pos, yaw: float = 0.0) -> None:
        """Place object `name` at `pos` (xy: standing on the table) with `yaw`; a fixed object's weld
        moves there (its world pose updates at the next physics step or `mj_forward`)."""
        if name not in self._objects:
            raise KeyError(f"unknown object {name!r}; the scene has {sorted(self._objects)}")
        z = self._objects[name].half_height + 0.0005 if len(pos) == 2 else pos[2]
        if self._objects[name].fixed:
            body = self.model.body(name).id
            self.model.body_pos[body] = [pos[0], pos[1], z]
            self.model.body_quat[body] = yaw_to_quat(yaw)
            return
        adr = self._obj_qadr[name]
        self.data.qpos[adr:adr + 3] = [pos[0], pos[1], z]
        self.data.qpos[adr + 3:adr + 7] = yaw_to_quat(yaw)

    def object_pos(self, name: str) -> np.ndarray:
        return self.data.body(name).xpos.copy()

    def object_quat(self, name: str) -> np.ndarray:
        return self.data.body(name).xquat.copy()

    def object_yaw(self, name: str) -> float:
        return quat_to_yaw(self.object_quat(name))

    def object_upright(self, name: str) -> float:
        """Cosine between the object's z axis and the world's (1 = upright)."""
        return float(self.data.body(name).xmat.reshape(3, 3)[2, 2])

    def object_spec(self, name: str):
        return self._objects[name]

    # ---- gripper ------------------------------------------------------------------------------
    def set_eef_target(self, pos, rotvec, at_time: float) -> None:
        """Move the end-effector target linearly from where it is now to (pos, rotvec) by `at_time`."""
        now = self.time
        self._seg_t = (now, max(float(at_time), now))
        self._seg_pos = (self.data.mocap_pos[self._mocap].copy(), np.asarray(pos, float).copy())
        self._seg_quat = (self.data.mocap_quat[self._mocap].copy(), rotvec_to_quat(rotvec))

    def hold(self) -> None:
        """Stop the target where the gripper is now."""
        self._seg_t = (self.time, self.time)
        pos, rotvec = self.eef_pose()
        self._seg_pos = (pos, pos.copy())
        q = rotvec_to_quat(rotvec)
        self._seg_quat = (q, q.copy())
        self._update_mocap(self.time)

    def eef_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured TCP position and rotation vector."""
        body = self.data.body("gripper")
        return body.xpos.copy(), quat_to_rotvec(body.xquat)

    def set_finger_opening(self, opening: float) -> None:
        """Per-finger target opening in metres, 0 (closed) .. FINGER_TRAVEL (open)."""
        self.data.ctrl[self._finger_act] = float(np.clip(opening, 0.0, FINGER_TRAVEL))

    def finger_opening(self) -> float:
        return float(np.mean(self.data.qpos[self._finger_qadr]))

    def finger_target(self) -> float:
        """The commanded per-finger opening (m), as `set_finger_opening` last set it."""
        return float(np.mean(self.data.ctrl[self._finger_act]))

    def fingers_touch(self, name: str) -> bool:
        """Whether both fingers are in contact with (any geom of) object `name`."""
        body = self.model.body(name).id
        fingers = {self.model.geom("finger_left_geom").id, self.model.geom("finger_right_geom").id}
        touching = set()
        for c in self.data.contact[: self.data.ncon]:
            pair = {int(c.geom1), int(c.geom2)}
            if body in (self.model.geom_bodyid[c.geom1], self.model.geom_bodyid[c.geom2]):
                touching |= pair & fingers
        return touching == fingers

    # ---- rendering ----------------------------------------------------------------------------
    @property
    def can_render(self) -> bool:
        return self._renderer is not None

    def render(self, camera: str) -> np.ndarray:
        if self._renderer is None:
            raise RuntimeError("this Simulation was built with render=False (state-only mode); no images")
        if camera not in CAMERA_KEYS:
            raise KeyError(f"unknown camera {camera!r}; expected one of {CAMERA_KEYS}")
        self._renderer.update_scene(self.data, camera=camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
