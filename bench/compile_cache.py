"""torch.compile cold and warm, for the benches' --compile-cache: the same compiled first call in two fresh
processes sharing a new, empty TORCHINDUCTOR_CACHE_DIR (diffusion_framework/common/hardware.py
use_compile_cache): the first pays the whole compile, the second what the cache leaves of it."""
from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time
from typing import Callable

from bench import baseline


def cpu_now() -> float:
    """This process's CPU seconds and its finished children's (the C++ compiler's)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def timed_first_call(fn: Callable[[], object]) -> dict:
    """`fn()` timed (wall and CPU seconds), and the inductor / AOTAutograd cache events it caused."""
    from torch._dynamo.utils import counters

    start, cpu = time.perf_counter(), cpu_now()
    fn()
    wall_s, cpu_s = time.perf_counter() - start, cpu_now() - cpu
    caches = {f"{group}_{event}": n for group in ("inductor", "aot_autograd")
              for event, n in counters[group].items() if "cache" in event}
    return {"first_call_s": round(wall_s, 2), "first_call_cpu_s": round(cpu_s, 2), "caches": caches}


def cold_and_warm(module: str, function: str, kwargs: dict, threads: int, root: str | None = None) -> dict:
    """`module.function(**kwargs)` (which returns `timed_first_call`'s dict) in a fresh process with an empty
    compile cache (cold), then in another with the cache the first left (warm); the cache is removed after.
    Both get `threads` compile workers (in-process for 1, so that the CPU seconds hold the whole compile)."""
    cache = tempfile.mkdtemp(prefix="inductor_cache_", dir=root)
    env = {"TORCHINDUCTOR_CACHE_DIR": cache,
           "TORCHINDUCTOR_COMPILE_THREADS": os.environ.get("TORCHINDUCTOR_COMPILE_THREADS", str(threads))}
    before = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # what the two processes inherit
    try:
        cold, warm = (baseline.call(baseline.REPO, module, function, kwargs, threads) for _ in range(2))
    finally:
        for k, v in before.items():
            if v is None:
                del os.environ[k]
            else:
                os.environ[k] = v
        shutil.rmtree(cache, ignore_errors=True)
    return {"threads": threads, "cold_first_call_s": cold["first_call_s"], "warm_first_call_s": warm["first_call_s"],
            "ratio": round(cold["first_call_s"] / warm["first_call_s"], 2),
            # CPU seconds: robust to other load on the machine
            "cold_cpu_s": cold["first_call_cpu_s"], "warm_cpu_s": warm["first_call_cpu_s"],
            "cpu_ratio": round(cold["first_call_cpu_s"] / warm["first_call_cpu_s"], 2),
            "cold_caches": cold["caches"], "warm_caches": warm["caches"]}
