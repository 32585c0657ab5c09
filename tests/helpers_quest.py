"""Quest captures for the tests: the oculus_reader APK's logcat lines built from known poses and buttons."""
from __future__ import annotations

from datetime import datetime, timezone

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


def stamp(t: float, fmt: str = "epoch", start: float = T0) -> str:
    """`start + t` (unix time) as logcat writes it: `-v epoch`, or threadtime (month-day time, UTC here)."""
    if fmt == "epoch":
        return f"{start + t:14.3f}"
    return datetime.fromtimestamp(round(start + t, 3), timezone.utc).strftime("%m-%d %H:%M:%S.%f")[:-3]


def line(t: float, text: str, fmt: str = "epoch", tag: str = "wE9ryARX", start: float = T0) -> str:
    """A logcat line (`fmt`: epoch or threadtime) of the app's tag (or another's: `tag`), as logcat pads it."""
    return f"{stamp(t, fmt, start)}  4321  4350 I {tag:<8}: {text}\n"


def frames(t0: float, t1: float, pose, fmt: str = "epoch", **kw) -> list[str]:
    return [line(t, message(pose, **kw), fmt) for t in np.arange(t0, t1 - 1e-9, DT)]


def write(tmp_path, lines, name="capture.txt") -> str:
    path = str(tmp_path / name)
    with open(path, "w") as f:
        f.write("--------- beginning of main\n")
        f.writelines(lines)
    return path
