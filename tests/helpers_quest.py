"""Quest captures for the tests: the oculus_reader APK's logcat lines built from known poses and buttons."""
from __future__ import annotations

import numpy as np

from diffusion_framework.common.rotation import rotvec_to_matrix

T0 = 1_700_000_000.0
DT = 0.02  # 50 Hz frames


def transform(pos, rotvec=(0.0, 0.0, 0.0)) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotvec_to_matrix(np.asarray(rotvec, float)), pos
    return m


def message(pose: np.ndarray | None, pressed=(), trigger=0.0, left: np.ndarray | None = None) -> str:
    """One frame as the oculus_reader APK logs it: transforms `l:`/`r:` (16 numbers, row-major) & buttons."""
    parts = [f"{k}:" + " ".join(f"{v:.6f}" for v in m.ravel()) for k, m in (("l", left), ("r", pose)) if m is not None]
    buttons = ["R", *pressed, "rightJS 0.000000 0.000000", f"rightTrig {trigger:.6f}", "rightGrip 0.000000"]
    return "|".join(parts) + "&" + ",".join(buttons)


def line(t: float, text: str) -> str:
    """A `logcat -v epoch` line of the app's tag."""
    return f"{T0 + t:14.3f}  4321  4350 I wE9ryARX: {text}\n"


def frames(t0: float, t1: float, pose, **kw) -> list[str]:
    return [line(t, message(pose, **kw)) for t in np.arange(t0, t1 - 1e-9, DT)]


def write(tmp_path, lines, name="capture.txt") -> str:
    path = str(tmp_path / name)
    with open(path, "w") as f:
        f.write("--------- beginning of main\n")
        f.writelines(lines)
    return path
