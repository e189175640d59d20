"""circumspect and torch in one process, in any order, on every backend.

Mesa's GL driver puts its LLVM into the global symbol scope, which crashed triton (imported by
``torch._dynamo``, hence by every ``torch.optim`` optimizer) when it was loaded afterwards:
SIGSEGV, no Python error. Each case runs in a fresh interpreter, because the crash depends on
what the process loaded before, and asserts exit status 0.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import textwrap

import pytest
from needs import need

HAS_TRITON = importlib.util.find_spec("triton") is not None

ENV = "env = cs.BatchEnv(4, config=cs.SceneConfig(resolution=32), steps=3{b}); env.reset(seed=0); env.step([1] * 4)"
OPTIMIZER = "opt = torch.optim.Adam(torch.nn.Linear(4, 4).parameters()); opt.step()"
CASES = {
    "env_then_optimizer": ["import circumspect as cs, torch", ENV, OPTIMIZER],
    "optimizer_then_env": ["import circumspect as cs, torch", OPTIMIZER, ENV],
    "renderer_then_import_triton": [
        "import circumspect as cs",
        "r = cs.Renderer({b0}); r.render(cs.generate_scene(cs.SceneConfig(resolution=32)), views=[0])",
        "import triton",
    ],
    "renderer_then_dynamo": ["import circumspect as cs", "r = cs.Renderer({b0})", "import torch._dynamo"],
    "make_vec_then_optimizer": [
        "import gymnasium as gym, circumspect as cs, torch",
        "env = gym.make_vec('circumspect/ActiveVision-v0', num_envs=2{b}); env.reset(seed=0)",
        OPTIMIZER,
        "env.close()",
    ],
    "make_then_optimizer": [
        "import gymnasium as gym, circumspect as cs, torch",
        "env = gym.make('circumspect/ActiveVision-v0'{b}); env.reset(seed=0)",
        OPTIMIZER,
        "env.close()",
    ],
    "env_then_compile": [
        "import circumspect as cs, torch",
        ENV,
        "f = torch.compile(lambda x: torch.sin(x) * 2)",
        "assert torch.allclose(f(torch.ones(8)), torch.sin(torch.ones(8)) * 2)",
    ],
}
BACKENDS = ("vulkan", "gl", "auto")
# torch.compile runs a C++ compiler (tens of seconds): once per backend that matters, so it is
# not run under "auto" (which picks vulkan here). Every other case runs on every backend.
PAIRS = [(case, b) for case in sorted(CASES) for b in BACKENDS if (case, b) != ("env_then_compile", "auto")]


def _script(case: str, backend: str) -> str:
    b = "" if backend == "auto" else f", backend={backend!r}"
    b0 = "" if backend == "auto" else f"backend={backend!r}"
    lines = [line.format(b=b, b0=b0) for line in CASES[case]]
    lines.append("print('finished')")
    return "\n".join(lines)


def _require_triton() -> None:
    need(HAS_TRITON, "triton is not installed: the clash it guards against cannot happen here")


@pytest.mark.parametrize(("case", "backend"), PAIRS)
def test_any_order_works(case: str, backend: str) -> None:
    _require_triton()
    env = {k: v for k, v in os.environ.items() if k != "CIRCUMSPECT_BACKEND"}
    done = subprocess.run(
        [sys.executable, "-X", "faulthandler", "-c", _script(case, backend)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert done.returncode == 0, (
        f"{case} on {backend}: exit {done.returncode}\n{done.stdout[-2000:]}\n{done.stderr[-4000:]}"
    )
    assert done.stdout.strip().endswith("finished")


def test_gl_preloads_triton_and_vulkan_does_not() -> None:
    """The guard runs exactly where a GL driver is initialised."""
    _require_triton()
    script = textwrap.dedent(
        """
        import sys, circumspect as cs, circumspect._load_order as lo
        cs.Renderer(backend="vulkan")
        assert not lo.gl_driver_loaded() and not lo.preloaded() and "triton" not in sys.modules
        cs.Renderer(backend="gl")
        assert lo.gl_driver_loaded() and set(lo.preloaded()) == {"triton"}, lo.preloaded()
        import triton
        print("finished")
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-4000:]


def test_unloadable_library_raises_instead_of_crashing() -> None:
    """Where the bundled library cannot be loaded first, a later import raises LoadOrderError."""
    _require_triton()
    script = textwrap.dedent(
        """
        import circumspect as cs, circumspect._load_order as lo
        lo.LLVM_BUNDLES["triton"] = ("_C", "no-such-library.so")
        cs.Renderer(backend="gl")
        try:
            import triton
        except cs.LoadOrderError as err:
            assert isinstance(err, ImportError) and "backend='vulkan'" in str(err), err
            print("refused")
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-4000:]
    assert done.stdout.strip() == "refused"
