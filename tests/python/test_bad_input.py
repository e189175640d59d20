"""Every public entry point with bad input: each raises the documented CircumspectError
subclass with a message naming the problem; none panics, crashes or silently succeeds."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from needs import need

import circumspect as cs

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "circumspect"
#: Where the training package's console scripts are installed (beside this interpreter).
SCRIPTS = Path(sys.executable).parent


def _no_panic(excinfo: pytest.ExceptionInfo[BaseException]) -> None:
    assert "panicked" not in str(excinfo.value).lower()
    assert type(excinfo.value).__name__ != "PanicException"


@pytest.mark.parametrize(
    ("fields", "needle"),
    [
        ({"min_objects": 0}, "min_objects"),
        ({"min_objects": 4, "max_objects": 3}, "min_objects"),
        ({"max_objects": 49}, "max_objects"),
        ({"shapes": ["cube"], "colours": ["red"], "min_objects": 1, "max_objects": 2}, "max_objects"),
        ({"stack_prob": -0.1}, "stack_prob"),
        ({"stack_prob": float("inf")}, "stack_prob"),
        ({"area_radius_m": 0.0}, "area_radius_m"),
        ({"size_jitter": float("nan")}, "size_jitter"),
        ({"object_size_m": "big"}, "object_size_m"),
        ({"occluder_size_m": [0.3, 0.3]}, "occluder_size_m"),
        ({"shapes": ["cube", "donut"]}, "shapes"),
        ({"colours": ["grey"]}, "colours"),
        ({"n_views": -3}, "n_views"),
        ({"n_views": 2.5}, "n_views"),
        ({"ring_radius_m": float("nan")}, "ring_radius_m"),
        ({"elevations_deg": [95.0]}, "elevations_deg"),
        ({"fov_y_deg": 0.0}, "fov_y_deg"),
        ({"resolution": 0}, "resolution"),
        ({"resolution": [64]}, "resolution"),
        ({"resolution": "64x64"}, "resolution"),
        ({"setup": None}, "setup"),
        ({"depth_noise": {"sigma": 0.01}}, "depth_noise"),
        ({"depth_noise": {"edge_dropout_prob": 1.5}}, "depth_noise"),
        ({"depth_noise": {"sigma_a_m": -0.001}}, "depth_noise"),
        ({"depth_noise": {"sigma_b_per_m": float("nan")}}, "depth_noise"),
        ({"depth_noise": 0.5}, "depth_noise"),
        ({"nonsense": 1}, "nonsense"),
        ({"seed": 3}, "seed"),
    ],
)
def test_scene_config_rejects_bad_fields_by_name(fields: dict, needle: str) -> None:
    with pytest.raises(cs.ConfigError, match=needle) as excinfo:
        cs.SceneConfig(**fields)
    assert isinstance(excinfo.value, ValueError)
    _no_panic(excinfo)


FLOAT_FIELDS = {
    "stack_prob": 0.5, "area_radius_m": 0.5, "size_jitter": 0.1, "object_size_m": 0.2,
    "ring_radius_m": 1.5, "ring_height_m": 1.0, "fov_y_deg": 45.0,
}  # fmt: skip
NON_FINITE = [float("nan"), float("inf"), float("-inf")]


@pytest.mark.parametrize("bad", NON_FINITE, ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("field", [*FLOAT_FIELDS, "occluder_size_m", "elevations_deg"])
def test_every_non_finite_config_float_is_refused_as_not_finite_naming_the_field(field: str, bad: float) -> None:
    value: object = [0.3, bad, 0.3] if field == "occluder_size_m" else [10.0, bad] if field == "elevations_deg" else bad
    with pytest.raises(cs.ConfigError) as excinfo:
        cs.SceneConfig(**{field: value})
    assert f"invalid config field `{field}`: must be a finite number, got " in str(excinfo.value)
    _no_panic(excinfo)
    # The same on the command line.
    need(BINARY.exists(), f"{BINARY} not built (make py-test builds it)")
    flag = "--" + field.replace("_", "-")
    text = ",".join(str(v) for v in value) if isinstance(value, list) else str(value)
    done = subprocess.run([str(BINARY), "scene", f"{flag}={text}"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert f"invalid config field `{field}`: must be a finite number, got " in done.stderr


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("sigma=0.01", "unknown parameter `sigma`"),
        ("sigma_a_m", "`sigma_a_m` is not NAME=VALUE"),
        ("sigma_a_m=much", "`much` is not a number"),
        ("sigma_a_m=-0.001", "invalid config field `depth_noise`: `sigma_a_m` must be >= 0"),
        ("edge_dropout_prob=nan", "invalid config field `depth_noise`: `edge_dropout_prob` must be a finite"),
    ],
)
def test_bad_depth_noise_flags_are_refused_naming_the_parameter(spec: str, needle: str) -> None:
    need(BINARY.exists(), f"{BINARY} not built (make py-test builds it)")
    done = subprocess.run([str(BINARY), "scene", "--depth-noise", spec], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and needle in done.stderr, done.stderr


def test_scene_config_from_json_rejects_garbage() -> None:
    for text in ["", "{", "[]", "null", '{"n_views": []}']:
        with pytest.raises(cs.ConfigError):
            cs.SceneConfig.from_json(text)


def test_generate_scene_bad_arguments() -> None:
    with pytest.raises(TypeError):
        cs.generate_scene("plain", 0, 0)  # type: ignore[arg-type]
    # Negative or oversized integers name the argument (pyo3 alone raises a bare OverflowError).
    with pytest.raises(cs.InvalidInputError, match=r"`seed`.*got -1"):
        cs.generate_scene(cs.SceneConfig(), -1, 0)
    with pytest.raises(cs.InvalidInputError, match=r"`index`.*got 18446744073709551616"):
        cs.generate_scene(cs.SceneConfig(), 0, 2**64)
    with pytest.raises(cs.InvalidInputError, match=r"`indices\[2\]`.*got -5"):
        cs.generate_scenes_batch(cs.SceneConfig(), 0, [0, 1, -5])
    with pytest.raises(TypeError, match="indices"):
        cs.generate_scenes_batch(cs.SceneConfig(), 0, "012")
    # The largest value still goes through: only the range of the type is checked here.
    assert cs.generate_scene(cs.SceneConfig(resolution=32), 2**64 - 1, 0).seed == 2**64 - 1
    # A config that cannot be satisfied in the area is rejected before any work.
    with pytest.raises(cs.ConfigError, match="area_radius_m"):
        cs.SceneConfig(setup="occluder", area_radius_m=0.3)


@pytest.fixture(scope="module")
def scene() -> cs.Scene:
    return cs.generate_scene(cs.SceneConfig(resolution=32), 0, 0)


@pytest.fixture(scope="module")
def renderer() -> cs.Renderer:
    return cs.Renderer()


def test_renderer_bad_input(renderer: cs.Renderer, scene: cs.Scene) -> None:
    with pytest.raises(cs.InvalidInputError, match="backend"):
        cs.Renderer(backend="metal")
    with pytest.raises(cs.InvalidInputError, match="view -1"):
        renderer.render(scene, views=[-1])
    with pytest.raises(cs.InvalidInputError, match="empty"):
        renderer.render(scene, views=[])
    with pytest.raises(cs.InvalidInputError, match="poses"):
        renderer.render(scene, poses=np.zeros((2, 3, 4)))
    with pytest.raises(cs.InvalidInputError, match="poses"):
        renderer.render(scene, poses=np.array([["a"] * 4] * 4))
    nan_pose = np.eye(4)
    nan_pose[0, 3] = np.nan
    with pytest.raises(cs.InvalidInputError, match="world_from_camera"):
        renderer.render(scene, poses=nan_pose[None])
    singular = np.zeros((1, 4, 4))
    with pytest.raises(cs.InvalidInputError, match="world_from_camera"):
        renderer.render(scene, poses=singular)
    with pytest.raises(TypeError):
        renderer.render("scene")  # type: ignore[arg-type]
    # The depth noise is seeded per rig view: a free pose has none, and is refused rather than
    # rendered exact; without noise in the config the flag changes nothing.
    noisy = cs.generate_scene(cs.SceneConfig(resolution=32, depth_noise=True), 0, 0)
    with pytest.raises(cs.InvalidInputError, match="depth_noise=True` needs `views`"):
        renderer.render(noisy, poses=np.eye(4, dtype=np.float32)[None], depth_noise=True)
    exact = renderer.render(scene, poses=np.asarray(scene.camera_poses())[:1], depth_noise=True)
    assert np.array_equal(exact["depth"], renderer.render(scene, views=[0])["depth"])


def test_batch_env_bad_construction() -> None:
    with pytest.raises(cs.InvalidInputError, match="num_envs"):
        cs.BatchEnv(0)
    with pytest.raises(cs.InvalidInputError, match="steps"):
        cs.BatchEnv(1, steps=0)
    for name in ("steps", "seed", "view_cache"):
        with pytest.raises(cs.InvalidInputError, match=rf"`{name}`.*got -1"):
            cs.BatchEnv(1, **{name: -1})
    with pytest.raises(cs.InvalidInputError, match=r"`num_envs`.*got -2"):
        cs.BatchEnv(-2)
    with pytest.raises(TypeError, match="num_envs"):
        cs.BatchEnv("2")  # type: ignore[arg-type]
    with pytest.raises(cs.InvalidInputError, match="actions"):
        cs.BatchEnv(1, actions=())
    with pytest.raises(cs.InvalidInputError, match="actions"):
        cs.BatchEnv(1, actions=(1.5, 2))
    with pytest.raises(cs.InvalidInputError, match="actions"):
        cs.BatchEnv(1, actions=((0, 1),))  # a ring move needs several rings
    with pytest.raises(cs.InvalidInputError, match="split.*`train`, `val` or `test`"):
        cs.BatchEnv(1, split="validation")
    with pytest.raises(cs.InvalidInputError, match="backend"):
        cs.BatchEnv(1, backend="directx")
    with pytest.raises(cs.DatasetError) as excinfo:
        cs.BatchEnv(1, source="/nonexistent/dump")
    assert isinstance(excinfo.value, OSError)
    assert "/nonexistent/dump" in str(excinfo.value)


@pytest.mark.parametrize(
    ("actions", "needle"),
    [
        (np.array([0, 1, 7]), "out of range"),
        (np.array([0, -1, 2]), "out of range"),
        (np.array([0, 1]), "shape"),
        (np.array([[0, 1, 2]]), "shape"),
        (np.array([0.0, 1.0, 2.0]), "dtype"),
        (np.array(["a", "b", "c"]), "dtype"),
        (np.array([True, False, True]), "dtype"),
        ([0, 1, 2**40], "out of range"),
        (None, "actions"),
    ],
)
def test_batch_env_bad_actions(actions: object, needle: str) -> None:
    env = cs.BatchEnv(3, config=cs.SceneConfig(resolution=16), steps=3)
    env.reset(seed=0)
    with pytest.raises(cs.ActionError, match=needle) as excinfo:
        env.step(actions)
    _no_panic(excinfo)
    assert env.frame() == 0


def test_batch_env_reset_with_a_negative_seed_names_it_and_keeps_the_episode() -> None:
    env = cs.BatchEnv(2, config=cs.SceneConfig(resolution=16), steps=3)
    obs, _ = env.reset(seed=4)
    env.step(np.array([0, 1]))
    with pytest.raises(cs.InvalidInputError, match=r"`seed`.*got -3") as excinfo:
        env.reset(seed=-3)
    _no_panic(excinfo)
    assert env.frame() == 1


@pytest.mark.parametrize(
    ("costs", "error", "needle"),
    [
        (np.array([[1.0, np.nan], [0.0, 1.0]]), cs.InvalidInputError, "NaN|nan"),
        (np.array([[1.0, -np.inf], [0.0, 1.0]]), cs.InvalidInputError, "inf"),
        (np.array([[np.inf, np.inf], [0.0, 1.0]]), cs.InfeasibleError, "nfeasible"),
        (np.ones(3), cs.InvalidInputError, "costs"),
        (np.ones((2, 2, 2, 2)), cs.InvalidInputError, "costs"),
        (np.array([[1 + 2j]]), cs.InvalidInputError, "dtype"),
        ("abc", cs.InvalidInputError, "costs"),
    ],
)
def test_assignment_bad_input(costs: object, error: type, needle: str) -> None:
    with pytest.raises(error, match=needle) as excinfo:
        cs.linear_sum_assignment(costs)
    _no_panic(excinfo)


def test_assignment_empty_is_empty() -> None:
    rows, cols = cs.linear_sum_assignment(np.zeros((0, 3)))
    assert rows.shape == (0,) and cols.shape == (0,)


def test_returns_and_success_bad_input() -> None:
    with pytest.raises(cs.InvalidInputError, match="deltas"):
        cs.mc_returns(np.ones(5, dtype=np.float32), 0.9)
    with pytest.raises(cs.InvalidInputError):
        cs.mc_returns(np.ones((2, 1), dtype=np.float32), 0.9)
    with pytest.raises(cs.InvalidInputError, match="gamma"):
        cs.mc_returns(np.ones((2, 3), dtype=np.float32), float("nan"))
    with pytest.raises(cs.InvalidInputError, match="inf|finite"):
        cs.rewards(np.array([[1.0, np.inf]], dtype=np.float32))
    with pytest.raises(cs.InvalidInputError, match="pred"):
        cs.success_rate(np.ones((2, 4)), np.ones((2, 5)))
    with pytest.raises(cs.InvalidInputError, match="shape"):
        cs.success_rate(np.array([[0.5, 0, 0, 0, 0]]), np.zeros((1, 5)))
    with pytest.raises(cs.InvalidInputError, match="tol|tau"):
        cs.success_rate(np.zeros((1, 5)), np.zeros((1, 5)), tau=-1.0)
    with pytest.raises(cs.InvalidInputError):
        cs.success_rate_batch([np.zeros((1, 5))], [])


def test_cli_bad_input_exits_nonzero_with_a_message() -> None:
    need(BINARY.exists(), f"{BINARY} not built (make builds it)")
    cases = [
        (["scene", "--setup", "spiral"], "--setup"),
        (["scene", "--resolution", "0"], "resolution"),
        (["render", "--out"], "--out"),
        (["render", "--setup", "plain", "--backend", "metal", "--out", "/tmp/x"], "backend"),
        (["nonsense"], "nonsense"),
    ]
    for args, needle in cases:
        out = subprocess.run([str(BINARY), *args], capture_output=True, text=True, timeout=60)
        assert out.returncode != 0, args
        assert needle in out.stderr, (args, out.stderr)
        assert "panicked" not in out.stderr, (args, out.stderr)


def test_no_panic_exception_type_is_reachable() -> None:
    # The hierarchy is rooted where the docs say.
    for name in cs.errors.__all__:
        cls = getattr(cs, name)
        assert issubclass(cls, cs.CircumspectError)
    assert issubclass(cs.DatasetError, OSError)
    assert issubclass(cs.ConfigError, ValueError)
    assert sys.modules["circumspect.errors"] is cs.errors


@pytest.mark.parametrize(
    ("script", "args", "needle"),
    [
        ("circumspect-train", ["--preset", "huge"], "preset"),
        ("circumspect-train", ["--num-envs", "0"], "num_envs"),
        ("circumspect-train", ["--updates", "-1"], "updates"),
        ("circumspect-train", ["--lr", "nan"], "learning rate"),
        ("circumspect-train", ["--setup", "spiral"], "setup"),
        ("circumspect-eval", ["--checkpoint", "/nonexistent/ckpt.pt"], "/nonexistent/ckpt.pt"),
    ],
)
def test_training_scripts_reject_bad_arguments(tmp_path: Path, script: str, args: list[str], needle: str) -> None:
    exe = SCRIPTS / script
    need(exe.exists(), f"{script} not installed at {exe} (make installs python/train)")
    out = subprocess.run(
        [str(exe), *args, "--runs-dir" if script == "circumspect-train" else "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, (args, out.returncode, out.stderr[-500:])
    assert needle in out.stderr, (args, out.stderr[-500:])
    assert "Traceback" not in out.stderr, out.stderr[-2000:]


def test_eval_rejects_a_garbage_checkpoint(tmp_path: Path) -> None:
    exe = SCRIPTS / "circumspect-eval"
    need(exe.exists(), f"circumspect-eval not installed at {exe} (make installs python/train)")
    bad = tmp_path / "garbage.pt"
    bad.write_bytes(b"garbage\n")
    args = [str(exe), "--checkpoint", str(bad), "--out", str(tmp_path / "out")]
    out = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "garbage.pt" in out.stderr and "Traceback" not in out.stderr, out.stderr[-1000:]
