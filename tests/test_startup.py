"""Start-up of the command line: a command imports what it needs (no torch for ORCA, no ROS in process, no
plotting unless asked), a policy's module is imported when that policy is made, and the compiled kernels
load from numba's cache in a later process instead of compiling again."""
from __future__ import annotations

import json
import os
import subprocess
import sys

REGISTRY_PROBE = """
import json, sys
def loaded():
    return {m for m in ("numba", "torch", "snce_nav.policies.orca_policy", "snce_nav.policies.sarl",
                        "snce_nav.policies.bc_policy") if m in sys.modules}
from snce_nav.policies.registry import make_policy
steps = {"import": loaded()}
make_policy("orca")
steps["orca"] = loaded()
make_policy("sarl")
steps["sarl"] = loaded()
print(json.dumps({k: sorted(v) for k, v in steps.items()}))
"""


def _python(code: str, kernel_cache=None) -> str:
    """The last line ``code`` prints in a new interpreter; ``kernel_cache``: its $SNCE_NAV_KERNEL_CACHE (an
    empty directory: no ORCA kernels compiled ahead of time, so numba's JIT runs them)."""
    env = None if kernel_cache is None else dict(os.environ, SNCE_NAV_KERNEL_CACHE=str(kernel_cache))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout.strip().splitlines()[-1]


def test_the_registry_imports_a_policys_module_only_when_that_policy_is_made(tmp_path):
    steps = json.loads(_python(REGISTRY_PROBE, kernel_cache=tmp_path))  # JIT: orca imports numba
    assert steps["import"] == []
    assert steps["orca"] == ["numba", "snce_nav.policies.orca_policy"]
    assert "snce_nav.policies.sarl" in steps["sarl"] and "snce_nav.policies.bc_policy" not in steps["sarl"]


def test_evaluate_with_orca_imports_neither_torch_nor_ros_nor_plotting():
    heavy = ("torch", "rclpy", "matplotlib", "tqdm", "rosbags", "mcap", "gymnasium")
    code = ("import io, contextlib, sys; from snce_nav.cli.main import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    assert main(['evaluate', '--policy', 'orca', '--episodes', '3', '--no-progress']) == 0\n"
            f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({heavy!r})))")
    assert _python(code) == "[]"


CACHE_PROBE = """
import json
import numpy as np
from snce_nav.sim import orca
from snce_nav.snce import key_kernel, key_loss

E, M = 2, 3
rng = np.random.default_rng(0)
pos = rng.uniform(-4, 4, (E, M, 2))
ones = np.ones((E, M), dtype=bool)
orca.crowd_orca_velocities(pos, np.zeros((E, M, 2)), -pos, np.full((E, M), 0.3), ones, ones, np.ones((E, M)),
                           np.zeros((E, M)))
B, H, K, HID, D = 4, 2, 3, 8, 4
f32 = lambda *shape: rng.standard_normal(shape).astype(np.float32)
keys = [f32(B, D), f32(B, H, 2), f32(B, H, K, 2), np.ones((B, H), bool), np.ones((B, H, K), bool)]
for kernel, weights in ((key_kernel.compiled_kernel, [f32(HID, 2), f32(H, HID), f32(D, HID), f32(D)]),
                        (key_kernel.compiled_deep_kernel, [f32(HID, 2), f32(HID), f32(HID, HID), f32(H, HID),
                                                           f32(D, HID), f32(D)])):
    key_loss._chunked(kernel, *keys, weights, np.float32(10.0), True, np.zeros((B, D), np.float32),
                      [np.zeros(w.shape, np.float32) for w in weights])
print(json.dumps({name: [sum(d.stats.cache_hits.values()), sum(d.stats.cache_misses.values())]
                  for name, d in (("orca", orca._crowd_kernel), ("fused", key_kernel.compiled_kernel),
                                  ("fused_deep", key_kernel.compiled_deep_kernel))}))
"""


def test_the_compiled_kernels_load_from_the_cache_in_a_second_process(tmp_path):
    # numba's JIT and its cache (an empty kernel cache: the ORCA kernels compiled ahead of time are not there)
    _python(CACHE_PROBE, kernel_cache=tmp_path)  # compiles and saves where the cache is cold (a fresh checkout)
    second = json.loads(_python(CACHE_PROBE, kernel_cache=tmp_path))
    assert second == {"orca": [1, 0], "fused": [1, 0], "fused_deep": [1, 0]}, second  # [cache hits, compilations]
