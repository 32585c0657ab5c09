"""A Robot adapter skeleton: copy this file, fill the four `my_sdk` calls, run the contract on it.

    cp diffusion_framework/env/robots/template.py my_lab/my_arm.py

and name it, with its arguments, in conf/robot/my_arm.yaml:

    _target_: my_lab.my_arm.MyArm
    host: 10.0.0.2
    gripper_pwm: {_target_: diffusion_framework.env.robots.base.GripperPWM, open_us: 1000.0, closed_us: 2000.0}

    python collect.py env=real robot@env.robot=my_arm teleop=spacemouse operator=alice

Safety rules every adapter keeps (the env checks too; an adapter must not rely on it):
  1. connect() is idempotent and raises ONE clear line naming the address on failure.
  2. command() refuses NaN/inf (`finite_command` raises ValueError) and clamps the gripper into `pwm`'s
     range; the arm is never sent a value it was not meant to get.
  3. every error in command()/get_state() stops the arm before it propagates; stop() never raises.
  4. get_state() stamps states with the env's clock (unix time, `time.time()`), when they are measured.
  5. command(target, pwm, at_time): be AT `target` at `at_time` (about one control period ahead), by
     interpolating on the arm's servo rate or handing the controller a move of that duration.
Then: `check_robot_contract(MyArm(...), WallClock())` (diffusion_framework/env/robots/conformance.py).
For typed config checks add a dataclass schema with `_target_` (as ur.py's URArmConfig) to configs.SCHEMAS["robot"].
"""
from __future__ import annotations

import time

import numpy as np

from diffusion_framework.env.robots.base import GripperPWM, Robot, RobotState, finite_command


class MyArm(Robot):
    """Your arm. Keyword-only arguments without defaults: their values live in the config."""

    def __init__(self, *, host: str, gripper_pwm: GripperPWM):
        self.host = host
        self.pwm = gripper_pwm  # the gripper's command range (the env clamps into it)
        self._arm = None  # the SDK's connection
        self._gripper = self.pwm.open_us

    def connect(self) -> None:
        if self._arm is not None:  # rule 1: idempotent
            return
        try:
            import my_sdk  # noqa: PLC0415 - your vendor's package; import it here, not at module level

            self._arm = my_sdk.connect(self.host)
        except Exception as err:  # noqa: BLE001 - rule 1: one clear line, with the address
            raise ConnectionError(f"MyArm: cannot connect to the arm at {self.host} ({err})") from None

    def get_state(self) -> RobotState:
        try:
            pose = np.asarray(self._arm.tcp_pose(), np.float64)  # x y z rx ry rz, base frame, rotation vector
        except Exception:
            self.stop()  # rule 3
            raise
        return RobotState(time.time(), pose, self._gripper)  # rule 4

    def command(self, target_pose: np.ndarray, gripper_pwm: float, at_time: float) -> None:
        try:
            pose, pwm = finite_command(target_pose, gripper_pwm)  # rule 2
            pwm = float(np.clip(pwm, self.pwm.low, self.pwm.high))
            self._arm.move_to(pose, duration=max(0.0, at_time - time.time()))  # rule 5
            self._arm.set_gripper(self.pwm.to_closure(pwm))
            self._gripper = pwm
        except Exception:
            self.stop()  # rule 3
            raise

    def stop(self) -> None:
        if self._arm is not None:
            try:
                self._arm.halt()  # hold where the arm is now
            except Exception:  # noqa: BLE001, S110 - rule 3: stop runs on error paths; log it in yours
                pass

    def close(self) -> None:
        if self._arm is not None:
            self._arm.disconnect()
            self._arm = None
