"""Every command the README and docs/ show is one that runs: each `python train.py|collect.py|
eval_real.py ...` and study line composes with its overrides (a misspelt key or group fails here),
and each argparse command (`python -m diffusion_framework.data ...`, the report, the Quest tool,
`bench/*.py`) parses its arguments. Placeholders like `<run dir>` become a dummy path; lines with
`...` or shell syntax are left out (and counted, so a doc cannot slip out of the check)."""
from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from diffusion_framework.configs import compose_config

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
HYDRA_MAINS = {"train.py": "train", "collect.py": "collect", "eval_real.py": "eval_real", "deploy.py": "deploy",
               "-m diffusion_framework.studies": "study",
               "-m diffusion_framework.env.calibrate": "collect"}  # calibrate composes collect.yaml's env
ARGPARSE_MODULES = ("diffusion_framework.data", "diffusion_framework.eval.report", "diffusion_framework.env.teleop.quest")
SHELL = re.compile(r"[;|$`]|&&|\bfor\b|\bdo\b|\bdone\b")


def shown_commands() -> list[tuple[str, str]]:
    """(doc name, command) for each `python ...` line of the docs' bash blocks (continuations joined) and code spans."""
    found = []
    for doc in DOCS:
        text = doc.read_text()
        for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
            for line in block.replace("\\\n", " ").splitlines():
                found.append((doc.name, line.strip()))
        prose = re.sub(r"```.*?```", "", text, flags=re.S)
        found += [(doc.name, span) for span in re.findall(r"`([^`]+)`", prose.replace("\n", " "))]
    return [(doc, line) for doc, line in found if re.match(r"(\.venv/bin/)?python3? ", line)]


def parsed(line: str) -> list[str] | None:
    """The command's words after `python`, placeholders filled; None for lines that are not one plain command."""
    code = line.split(" #")[0]
    if "..." in code or SHELL.search(code):
        return None
    line = re.sub(r"<[^>]+>", "/tmp/placeholder", line)
    return shlex.split(line, comments=True)[1:]


def hydra_overrides(words: list[str]) -> list[str]:
    """The overrides Hydra's compose API takes: flags and hydra.* dropped, a sweep's first value kept."""
    kept, skip = [], False
    for word in words:
        if skip or word.startswith("-") or word.startswith(("hydra.", "hydra/")):
            skip = word in ("--cfg", "-c", "--package", "-p")  # Hydra's flags that take a value
            continue
        key, _, value = word.partition("=")
        if "," in value and not re.search(r"[\[\]{}]", value):
            value = value.split(",")[0]
        kept.append(f"{key}={value}")
    return kept


COMMANDS = [(doc, line, parsed(line)) for doc, line in shown_commands()]
HYDRA = [(doc, line, words) for doc, line, words in COMMANDS if words and
         (words[0] in HYDRA_MAINS or " ".join(words[:2]) in HYDRA_MAINS)]
ARGPARSE = [(doc, line, words) for doc, line, words in COMMANDS if words and
            (words[0].startswith("bench/") or (words[0] == "-m" and words[1] in ARGPARSE_MODULES))]


def test_the_docs_show_commands_and_most_are_checked():
    assert len(COMMANDS) > 80
    checked = len(HYDRA) + len(ARGPARSE)
    assert checked >= 0.75 * len(COMMANDS), [line for _, line, words in COMMANDS if words is None]


@pytest.mark.parametrize("doc,line,words", HYDRA, ids=[f"{d}:{w[0] if w[0] != '-m' else w[1]}" for d, _, w in HYDRA])
def test_each_hydra_command_composes(doc, line, words):
    name = HYDRA_MAINS.get(words[0]) or HYDRA_MAINS[" ".join(words[:2])]
    rest = words[1:] if words[0] != "-m" else words[2:]
    if name == "deploy" and not (ROOT / "conf" / "deploy.yaml").exists():
        pytest.fail(f"{doc} shows deploy.py, which does not exist")
    try:
        compose_config(name, hydra_overrides(rest))
    except Exception as exc:  # noqa: BLE001 - the message is the point
        pytest.fail(f"{doc}: `{line}` does not compose: {exc}")


DRIVER = r"""
import argparse, json, runpy, sys
class Parsed(Exception):
    pass
original = argparse.ArgumentParser.parse_args
def parse_then_stop(self, args=None, namespace=None):
    original(self, args, namespace)
    raise Parsed()
argparse.ArgumentParser.parse_args = parse_then_stop
failures = []
for words in json.loads(sys.argv[1]):
    target, argv = (words[1], words[2:]) if words[0] == "-m" else (words[0], words[1:])
    sys.argv = [target, *argv]
    try:
        if words[0] == "-m":
            runpy.run_module(target, run_name="__main__", alter_sys=True)
        else:
            runpy.run_path(target, run_name="__main__")
        failures.append([words, "ran without parsing its arguments"])
    except Parsed:
        pass
    except SystemExit as exc:
        if exc.code not in (0, None) or "--help" not in argv:
            failures.append([words, f"exit {exc.code}"])
print(json.dumps(failures))
"""


def test_each_argparse_command_parses():
    """One process for all of them (torch is imported once); parsing stops each before it runs."""
    words = [w for _, _, w in ARGPARSE]
    out = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(words)], cwd=ROOT, capture_output=True,
                         text=True, timeout=300,
                         env={**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": "osmesa", "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr[-3000:]
    failures = json.loads(out.stdout.strip().splitlines()[-1])
    assert not failures, "\n".join(f"{' '.join(w)}: {why}" for w, why in failures) + "\n" + out.stderr[-3000:]
