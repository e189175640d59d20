"""A forked child (a PyTorch DataLoader worker, `multiprocessing` with the fork start method)
gets copies of its parent's `Renderer`s and `BatchEnv`s, but none of the graphics driver's
threads. Dropping such a copy used to wait for a device queue that nothing in the child
would ever drain, and the child hung holding the GIL. Each case runs in its own process
under a timeout, so a hang fails the test instead of stalling the suite."""

from __future__ import annotations

import subprocess
import sys

import pytest

PARENT = """
import gc, os, sys
import circumspect as cs
config = cs.SceneConfig(resolution=32)
renderer = cs.Renderer({backend})
renderer.render(cs.generate_scene(config, seed=0, index=0), views=[0])
env = cs.BatchEnv(2, config=config, steps=3{env_backend})
env.reset(seed=0)
env.step([1, 1])
pid = os.fork()
if pid == 0:
    {child}
    os._exit(0)
_, status = os.waitpid(pid, 0)
print("child exit", os.waitstatus_to_exitcode(status), flush=True)
env.step([2, 2])  # the parent's objects still work after the fork
renderer.render(cs.generate_scene(config, seed=0, index=1), views=[1])
print("parent ok", flush=True)
"""

CHILDREN = {
    # The garbage collector drops the copies (what a DataLoader worker does sooner or later).
    "drop": "del renderer, env; gc.collect()",
    # A multiprocessing child of the fork start method (how DataLoader workers start on
    # Linux): it drops the copies and ends the way such children do (os._exit).
    "multiprocessing": (
        "import multiprocessing as mp\n"
        "def work():\n"
        "    global renderer, env\n"
        "    del renderer, env\n"
        "    gc.collect()\n"
        "ctx = mp.get_context('fork')\n"
        "p = ctx.Process(target=work); p.start(); p.join(60)\n"
        "os._exit(0 if p.exitcode == 0 else 1)"
    ),
}


@pytest.mark.parametrize("backend", ["vulkan", "gl"])
@pytest.mark.parametrize("child", sorted(CHILDREN))
def test_a_forked_child_drops_its_copies_of_renderers_and_envs_without_hanging(child: str, backend: str) -> None:
    script = PARENT.format(
        backend=repr(backend), env_backend=f", backend={backend!r}", child=CHILDREN[child].replace("\n", "\n    ")
    )
    try:
        done = subprocess.run([sys.executable, "-X", "faulthandler", "-c", script], capture_output=True, text=True,
                              timeout=60)  # fmt: skip
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"hung (a forked child dropping the parent's device copies?): {e.stdout!r} {e.stderr!r}")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "child exit 0" in done.stdout and "parent ok" in done.stdout, done.stdout


RAYON_PARENT = """
import os, sys
import numpy as np
import circumspect as cs
config = cs.SceneConfig(resolution=32, depth_noise=True)
costs = np.random.default_rng(0).random((64, 6, 6))

def work():
    scenes = cs.generate_scenes_batch(config, seed=3, indices=list(range(8)))
    rows, cols = cs.linear_sum_assignment(costs)
    env = cs.BatchEnv(4, config=config, steps=3)
    obs, _ = env.reset(seed=0)
    obs, _ = env.step([1, 1, 1, 1])
    return [s.to_json() for s in scenes], np.asarray(cols).tobytes(), np.asarray(obs["depth"]).tobytes()

expected = work()  # the parent's rayon pool is up and busy before the fork
pid = os.fork()
if pid == 0:
    os._exit(0 if work() == expected else 3)
_, status = os.waitpid(pid, 0)
print("child exit", os.waitstatus_to_exitcode(status), flush=True)
"""


def test_a_forked_child_runs_rayon_parallel_calls_after_its_parent_used_them() -> None:
    """The batched scene generator, the batched assignment and a BatchEnv with depth noise
    spread their work over rayon; in a child forked after the parent used rayon they run on a
    pool of the child's own (the inherited one has no threads) and give the parent's results."""
    try:
        done = subprocess.run([sys.executable, "-X", "faulthandler", "-c", RAYON_PARENT], capture_output=True,
                              text=True, timeout=120)  # fmt: skip
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"hung (rayon work queued on the parent's pool, which has no threads in the child?): {e.stderr!r}")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "child exit 0" in done.stdout, done.stdout
