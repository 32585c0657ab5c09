"""Measure the same bench function against the library code of another git revision, in one run.

`tree(rev)` exports `rev` (git archive, no checkout touched) and lays the current bench/ over it, so
both sides run identical benchmark code and only the framework differs. `call(root, ...)` runs one
measurement in a fresh process with `root` first on sys.path; alternate the sides and take medians.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DRIVER = """import json, sys
sys.path.insert(0, sys.argv[1])
import torch
torch.set_num_threads(int(sys.argv[4]))
torch.manual_seed(0)
module = __import__(sys.argv[2], fromlist=["_"])
print("BENCH-RESULT " + json.dumps(getattr(module, sys.argv[3])(**json.loads(sys.argv[5]))))
"""


def tree(rev: str) -> Path:
    """A directory holding `rev`'s code with the current bench/ laid over it (cached per commit)."""
    sha = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=REPO, capture_output=True,
                         text=True)
    if sha.returncode:
        raise SystemExit(f"--baseline {rev}: not a commit of {REPO} ({sha.stderr.strip()})")
    root = Path(tempfile.gettempdir()) / f"diffusion_framework_{sha.stdout.strip()[:12]}"
    if not (root / "conf").is_dir():
        root.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "archive", sha.stdout.strip()], cwd=REPO, capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(root)], input=archive.stdout, check=True)
    shutil.copytree(REPO / "bench", root / "bench", dirs_exist_ok=True)
    return root


def call(root: Path, module: str, function: str, kwargs: dict, threads: int) -> dict:
    """`module.function(**kwargs)` run in a new process with `root`'s code; its JSON-able result."""
    proc = subprocess.run([sys.executable, "-c", DRIVER, str(root), module, function, str(threads), json.dumps(kwargs)],
                          cwd=root, capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("BENCH-RESULT ")]
    if proc.returncode or not lines:
        raise RuntimeError(f"{module}.{function} in {root} failed:\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1].removeprefix("BENCH-RESULT "))
