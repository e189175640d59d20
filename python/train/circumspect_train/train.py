"""Train the scene model and its Q head together on live episodes (docs/learning.md).

Each update runs one batch of ``num_envs`` episodes of T = ``steps`` frames. At every frame
the model sees the current RGB-D image, every stream's per-env loss is computed and summed
into δ[b, i], and the next move is chosen ε-greedily from the Q head (the episode itself is
``rollout.run_episode``). The Q targets are ``--q-target``'s: the counterfactual peek targets
by default, or the Monte-Carlo returns of the rewards r_i = δ_i − δ_{i+1}
(``circumspect.mc_returns``), raw or less their batch mean; the supervised loss (mean δ, with
the ``exists`` stream weighted ``exists_weight``) and the Q loss are minimised together, with
backpropagation through time over the whole episode.

Run ``circumspect-train --help`` for the flags; ``torchrun --nproc-per-node N -m
circumspect_train.train ...`` trains with DistributedDataParallel (gloo on CPU, nccl on CUDA).
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.tensorboard import SummaryWriter

import circumspect as cs
from circumspect_train import checkpoint, output_lock, rl, streams
from circumspect_train.averaging import WeightAverage
from circumspect_train.cli import parse, run_cli
from circumspect_train.envs import (
    EnvArgs,
    largest_moves,
    make_env,
    pick_device,
    rig_for,
    scene_seed,
    sweep_actions,
)
from circumspect_train.jobs import progress_bar
from circumspect_train.model import DirectionInputs, ModelConfig, SceneModel, model_config
from circumspect_train.rollout import Episode, q_target_correlation, run_episode, view_cache_hit_share

# Logged metrics that measure time, not learning: they differ between any two runs, so
# determinism checks (scripts/kill_resume.py) leave them out.
TIMING_METRICS = frozenset(
    {"charts/episodes_per_s", "charts/env_time_share", "charts/env_busy_share", "charts/peek_share"}
)


@dataclass
class Args(EnvArgs):
    """Arguments of a training run."""

    exp_name: str = "circumspect"
    """Experiment name; the run name is ``{exp_name}__{setup}__s{seed}`` unless ``run_name`` is given."""
    run_name: str | None = None
    """Explicit run name (directory under ``runs_dir``)."""
    runs_dir: str = "runs"
    """Directory holding one sub-directory per run: TensorBoard logs, checkpoint, args."""
    seed: int = 1
    """Seed of everything: weights, exploration, scene sequence."""
    setup: str = "plain"
    """Scene setup: ``plain`` or ``occluder``."""
    min_objects: int = 3
    """Fewest objects per scene."""
    env_groups: int = 1
    """Split each batch into this many env groups that take turns: while the model acts on
    one group, the previous group's env step (scene rendering) runs in a background thread.
    Each group is one forward pass, so batchnorm normalises over num_envs / env_groups envs.
    1 = one env, no overlap. A dataset source always uses 1. On a 2-core CPU it only pays
    with ``--threads 1`` (the env thread needs a core of its own), and is then slower than
    the default (docs/benchmarks.md, "Training")."""
    updates: int = 500
    """Training updates; each runs one batch of episodes per rank."""
    max_minutes: float | None = None
    """Stop (with a checkpoint) after this many minutes of training, whatever ``updates`` says."""
    source: str = "live"
    """``live`` (render on demand, reseeded per update) or a dataset directory (in order; one process)."""
    backend: str | None = None
    """Renderer backend passed to the env (None = its default)."""
    view_cache: int = cs.DEFAULT_VIEW_CACHE
    """Views kept per env for revisits within an episode (``BatchEnv(view_cache=...)``): a view
    seen again is copied, not rendered again (same bytes). 0 renders every frame."""
    preset: str = "small"
    """Model sizes and design: ``small`` (2-core CPU; ours, and the training defaults of
    ``direction_head``, ``sweep_frames`` and ``reward_streams``), ``paper`` (GPU) or
    ``small-paper`` (``small``'s sizes), both the paper's design."""
    cnn_channels: tuple[int, ...] | None = None
    """Override: output channels of the 5 conv layers."""
    lstm_hidden: int | None = None
    """Override: LSTM units."""
    fc_width: int | None = None
    """Override: width of the fully connected block."""
    embedding: int | None = None
    """Override: scene embedding size."""
    head_hidden: int | None = None
    """Override: hidden width of the stream and Q heads."""
    decoder_hidden: int | None = None
    """Override: hidden units of the enumerate decoder LSTM."""
    enumerate_head: str | None = None
    """Override: ``pairs`` (per-pair readout with a memory across frames) or ``decoder`` (the
    paper's LSTM decoder with Hungarian matching)."""
    geometry_input: bool | None = None
    """Override: the point map (from depth) as three more CNN input channels."""
    query_from_pairs: bool | None = None
    """Override: exists and locate answer from the pair memory."""
    q_memory: bool | None = None
    """Override: the Q head also reads the pair memory."""
    q_detach: bool | None = None
    """Override: the Q loss does not train the shared CNN-LSTM."""
    dueling: bool | None = None
    """Override: dueling Q head (V + A − mean A)."""
    q_coverage: bool | None = None
    """Override: the Q head also reads how much of the placement area each action's view would
    show for the first time (on in the ``small`` preset)."""
    q_mirror: bool | None = None
    """Override: the Q head tells the moves apart only by what they would lead to, in a form
    that a mirror image of the scene leaves as it is (|x| of each pair after the move, the
    visit counts of both sides added), so it cannot prefer a direction for itself."""
    q_mirror_signed: bool | None = None
    """Override: with ``q_mirror``, each pair's lateral position after a move and the move's
    visit counts enter oriented along the move (x times its direction; the views ahead and
    behind) instead of as |x| and the two sides added: the same symmetry, keeping which side
    of the move the pairs and the seen views lie on."""
    direction_head: bool | None = None
    """Override: a head of its own for the first move's direction: at an episode's first frame
    it reads each pair's presence and position and the Q head's and the coverage input's ±m
    differences, and sets the difference of the ±m moves' values that the policies act on. It
    learns from the sweep twins' δ (needs ``sweep_frames``): the −m sweep's mean δ minus the
    +m sweep's. Default: on in the ``small`` preset where the run can train it (``q_target``
    peek, a live source and the per-pair readout; off otherwise), off in ``paper`` and
    ``small-paper``."""
    direction_hold: int | None = None
    """Override: with the direction head, the decisions of an episode, from the first on, whose
    ±m difference the first frame's prediction sets (1 in every preset)."""
    direction_lr: float = 3e-3
    """Adam learning rate of the direction head."""
    direction_replay_updates: int = 100
    """With the direction head: keep its inputs and targets of the last this many updates, and
    after each update take ``direction_replay_steps`` more Adam steps of the head alone on them."""
    direction_replay_steps: int = 4
    """Direction-head-only steps per update."""
    direction_replay_batch: int = 256
    """States per direction-head-only step."""
    lr: float = 2e-3
    """Adam learning rate (of everything but the readout's own layers and the Q head)."""
    readout_lr: float = 6e-3
    """Adam learning rate of the per-pair readout's own layers (its dense head learns from
    per-cell targets and takes a larger step than the recurrent trunk)."""
    q_lr: float = 1e-3
    """Adam learning rate of the Q head."""
    max_grad_norm: float = 20.0
    """Gradient norm clip."""
    ema_decay: float = 0.95
    """Keep a running average of the weights, w̄ ← d_t·w̄ + (1 − d_t)·w after update t with
    d_t = min(ema_decay, (1 + t)/(10 + t)) (averaging.py), in the checkpoint beside the last
    update's weights; ``circumspect-eval`` evaluates the average. Training acts and learns
    with its own weights either way (0: off, the paper's last weights)."""
    gamma: float = 0.9
    """Discount of the Monte-Carlo returns (``q_target`` mc and advantage)."""
    q_target: str = "peek"
    """What Q(s_i, u) is regressed on (rl.py): ``mc``, the paper's Monte-Carlo return G_i of the
    taken action; ``advantage``, G_i minus the batch's mean G_i at frame i; ``peek``, for every
    action at ``peek_frames`` frames of each episode, how much lower than the mean over actions
    its next δ is (the env's ``peek``, counterfactual and one-step)."""
    peek_frames: int = 2
    """With ``q_target=peek``: frames per episode (drawn at random) whose every action is peeked."""
    peek_window: int = 0
    """With ``q_target=peek``: draw the peeked frames from the first ``peek_window`` decisions
    of an episode only (0: from all of them)."""
    peek_first: bool = False
    """With ``q_target=peek``: also peek the first decision of every episode, on top of the
    ``peek_frames`` drawn from the others (the first move sets the direction of the sweep that
    the greedy policy then keeps)."""
    peek_bootstrap: float = 0.0
    """With ``q_target=peek``: each action's target also counts γ = this times the best Q of
    the state it leads to (the Q head's estimate, at the peeked frame, of what the following
    move gains there), so a view that sets up a good next move scores higher (0: one-step targets)."""
    sweep_frames: int | None = None
    """With ``q_target=peek``: at the first decision of every episode, also regress Q of the
    two largest moves (±m, ±5 by default) on how much lower than their mean the δ of a sweep of
    that move is, averaged over its next this many frames (seen through a twin env's ``peek``,
    no gradient): the greedy policy keeps its first move, so that move sets the direction of a
    whole sweep, where a peek sees one frame (0: off). Default: 5 (at most ``steps`` − 1)
    with the direction head, which learns from these sweeps, 0 without it."""
    sweep_every: int = 1
    """With ``sweep_frames``: run the sweep twins on every this many updates only (updates 0,
    N, 2N, …), which divides their cost by N; the other updates have no sweep targets."""
    q_replay_updates: int = 0
    """With ``q_target=peek`` and the detached action-conditioned Q head: keep the peeked states
    of the last this many updates, and after each update take ``q_replay_steps`` more Adam
    steps of the Q head alone on them (0: off, the Q head learns from each update's peeks once)."""
    q_replay_steps: int = 4
    """Q-only steps per update with ``q_replay_updates``."""
    q_replay_batch: int = 256
    """Peeked states per Q-only step."""
    q_coef: float = 1.0
    """Weight of the Q loss next to the supervised loss."""
    exists_weight: float | None = None
    """Weight of the ``exists`` stream in the supervised loss; the others weigh 1. (δ, whose
    drops are the rewards, stays the plain sum.) Default: 25 where exists has a head of its own
    (at 1 its gradient was drowned by the larger losses and the small model did not learn it
    in minutes), 1 where it reads the pair memory (``query_from_pairs``)."""
    dense_weight: float = 1.0
    """Weight of the per-pair readout's dense per-cell loss (``streams.dense_loss``; not part of δ)."""
    screen_uv_visible_only: bool = False
    """Count the screen stream's uv error only where the queried object is visible (the earlier
    definition, under which hiding the object lowers δ)."""
    reward_streams: tuple[str, ...] | None = None
    """The streams whose summed losses make the δ that the rewards and the Q targets are drops
    of. Default: every stream but ``screen`` in the ``small`` preset (whose loss drops most
    when the camera turns back to the objects it saw, docs/learning.md), all seven (the paper's
    δ) in ``paper`` and ``small-paper``. The supervised loss and the evaluation's δ always sum
    all seven."""
    eps_start: float = 1.0
    """ε_0 of the ε-greedy schedule."""
    eps_decay: float = 0.9999
    """ε_j = eps_decay · ε_{j−1}, j counting training episodes per env."""
    eps_floor: float = 0.0
    """Lower bound of ε."""
    checkpoint_every: int = 50
    """Write the checkpoint every this many updates (and at the end)."""
    resume: bool = False
    """Continue the run from its checkpoint (same run name), with the direction head, sweep
    frames and reward streams it trained with where they are not given (``as_resumed``)."""
    device: str = "auto"
    """``auto`` (CUDA if available), ``cpu``, ``cuda`` or ``cuda:N``."""
    torch_deterministic: bool = True
    """Set ``torch.backends.cudnn.deterministic``."""
    progress: bool = True
    """Show a tqdm progress bar."""


@dataclass
class Rank:
    """Where this process sits in a (possibly single-process) distributed job."""

    rank: int
    world_size: int
    local_rank: int

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def run_name(args: Args) -> str:
    """The run's directory name: explicit, or derived from the experiment, setup and seed."""
    return args.run_name or f"{args.exp_name}__{args.setup}__s{args.seed}"


PRESET_REWARD_STREAMS: dict[str, tuple[str, ...]] = {
    "paper": streams.STREAMS,
    "small": tuple(name for name in streams.STREAMS if name != "screen"),
    "small-paper": streams.STREAMS,
}
"""Each preset's ``reward_streams`` where a run does not give them."""

PRESET_DIRECTION_HEAD: dict[str, bool] = {"paper": False, "small": True, "small-paper": False}
"""Whether a run of each preset trains the direction head where it does not say (and can)."""

DEFAULT_SWEEP_FRAMES = 5
"""``sweep_frames`` where a run with the direction head does not give it."""


def with_preset_defaults(args: Args) -> Args:
    """``args`` with the training settings that it leaves to the preset filled in
    (``direction_head``, ``sweep_frames``, ``reward_streams``), as :func:`train` runs them and
    its ``args.json`` records them; given values are kept, so applying it twice changes nothing.
    The preset's direction head is dropped where the run cannot train it (Monte-Carlo or
    advantage targets, a dataset source, the LSTM decoder): it learns from live sweep twins'
    peeks and reads the per-pair readout."""
    preset = model_config(args.preset, enumerate_head=args.enumerate_head)  # a clear error for an unknown preset
    head = args.direction_head
    if head is None:
        trainable = args.q_target == "peek" and args.source == "live" and preset.enumerate_head == "pairs"
        head = PRESET_DIRECTION_HEAD[args.preset] and trainable
    sweep = args.sweep_frames
    if sweep is None:
        sweep = min(DEFAULT_SWEEP_FRAMES, max(0, args.steps - 1)) if head else 0
    rewarded = args.reward_streams if args.reward_streams is not None else PRESET_REWARD_STREAMS[args.preset]
    return dataclasses.replace(args, direction_head=head, sweep_frames=sweep, reward_streams=tuple(rewarded))


def as_resumed(args: Args) -> Args:
    """With ``resume``: ``args`` with the settings that it leaves to the preset taken from the
    run's checkpoint instead (its direction head, sweep frames and reward streams, as it
    trained), so that ``--resume`` continues a run as it was, also one of earlier defaults.
    Unchanged without ``resume`` or a checkpoint."""
    path = Path(args.runs_dir) / run_name(args) / "checkpoint.pt"
    unset = args.direction_head is None or args.sweep_frames is None or args.reward_streams is None
    if not args.resume or not unset or not path.is_file():  # nothing to take: do not load it
        return args
    payload = checkpoint.load(path)
    saved = payload["state"]["args"]
    filled: dict[str, Any] = {}
    if args.direction_head is None:  # and its sweeps, unless a head is asked for anew
        filled["direction_head"] = checkpoint.model_config_of(payload).direction_head
        if args.sweep_frames is None:
            filled["sweep_frames"] = int(saved.get("sweep_frames") or 0)
    if args.reward_streams is None:
        filled["reward_streams"] = tuple(saved.get("reward_streams") or streams.STREAMS)
    return dataclasses.replace(args, **filled)


def model_config_from_args(args: Args, n_actions: int, n_views: int = 36, n_rings: int = 1) -> ModelConfig:
    """The preset with every given size flag applied, fitted to the env."""
    return model_config(
        args.preset,
        resolution=(args.resolution, args.resolution),
        max_objects=args.max_objects,
        n_actions=n_actions,
        n_views=n_views,
        n_rings=n_rings,
        cnn_channels=args.cnn_channels,
        lstm_hidden=args.lstm_hidden,
        fc_width=args.fc_width,
        embedding=args.embedding,
        head_hidden=args.head_hidden,
        decoder_hidden=args.decoder_hidden,
        enumerate_head=args.enumerate_head,
        geometry_input=args.geometry_input,
        query_from_pairs=args.query_from_pairs,
        q_memory=args.q_memory,
        q_detach=args.q_detach,
        dueling=args.dueling,
        q_coverage=args.q_coverage,
        q_mirror=args.q_mirror,
        q_mirror_signed=args.q_mirror_signed,
        direction_head=args.direction_head,
        direction_hold=args.direction_hold,
    )


def design_flags(preset: str) -> list[str]:
    """The flags that give any preset the design of ``preset``: its enumerate head, every
    on/off choice of the network that has a flag (not its sizes) and its reward streams.
    ``--preset paper`` with ``design_flags("small")`` trains our heads and rewards at the
    paper's sizes (scripts/gpu_experiment.sh)."""
    config = model_config(preset)
    flags = {f.name for f in dataclasses.fields(Args)}
    out: list[str] = []
    for f in dataclasses.fields(ModelConfig):
        if f.name not in flags:
            continue
        value, flag = getattr(config, f.name), "--" + f.name.replace("_", "-")
        if f.name == "direction_head":  # a training default of the preset's, not its network's
            value = PRESET_DIRECTION_HEAD[preset]
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, str):
            out += [flag, value]
    return [*out, "--reward-streams", *PRESET_REWARD_STREAMS[preset]]


def parameter_groups(model: SceneModel, args: Args) -> list[dict[str, Any]]:
    """Adam parameter groups: the per-pair readout at ``readout_lr``, the Q head at ``q_lr``,
    the direction head at ``direction_lr``, everything else at ``lr``."""
    named = list(model.named_parameters())
    readout = [p for name, p in named if name.startswith("readout.")]
    q_head = [p for name, p in named if name.startswith("q_head.")]
    direction = [p for name, p in named if name.startswith("direction.")]
    rest = [p for name, p in named if not name.startswith(("readout.", "q_head.", "direction."))]
    groups: list[dict[str, Any]] = [{"params": rest, "lr": args.lr}, {"params": q_head, "lr": args.q_lr}]
    if readout:
        groups.append({"params": readout, "lr": args.readout_lr})
    if direction:
        groups.append({"params": direction, "lr": args.direction_lr})
    return groups


def make_optimizer(model: SceneModel, args: Args) -> torch.optim.Adam:
    """Adam over :func:`parameter_groups`, with its fused kernel: that one takes the exact square
    root, where the default kernel calls MKL's ``sqrt``, whose last bits depend on the CPU
    (``numerics``)."""
    return torch.optim.Adam(parameter_groups(model, args), lr=args.lr, fused=True)


def exists_weight(args: Args, config: ModelConfig) -> float:
    """The exists stream's weight in the supervised loss (``Args.exists_weight``)."""
    if args.exists_weight is not None:
        return args.exists_weight
    return 1.0 if config.enumerate_head == "pairs" and config.query_from_pairs else 25.0


def init_distributed() -> Rank:
    """Join the ``torchrun`` process group if there is one (gloo on CPU, nccl on CUDA)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = Rank(int(os.environ.get("RANK", "0")), world_size, int(os.environ.get("LOCAL_RANK", "0")))
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return rank


def rng_states(action_rng: torch.Generator) -> dict[str, Any]:
    """Every RNG state a resumed run needs."""
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "action": action_rng.get_state(),
    }


def set_rng_states(states: dict[str, Any], action_rng: torch.Generator) -> None:
    """Inverse of :func:`rng_states`."""
    random.setstate(states["python"])
    np.random.set_state(states["numpy"])
    torch.set_rng_state(states["torch"])
    if torch.cuda.is_available() and states["cuda"]:
        torch.cuda.set_rng_state_all(states["cuda"])
    action_rng.set_state(states["action"])


def train(args: Args) -> Path:
    """Run (or resume) a training run; returns its directory."""
    args = with_preset_defaults(as_resumed(args))
    _check_args(args)
    ranks = init_distributed()
    if args.source != "live" and ranks.world_size > 1:
        raise ValueError("distributed training needs source='live' (a dataset has one scene sequence)")
    device = pick_device(args.device, ranks.local_rank)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    torch.set_num_threads(args.threads)
    run_dir = Path(args.runs_dir) / run_name(args)
    if not ranks.is_main:
        return _train(args, ranks, device, run_dir)
    with output_lock.exclusive(run_dir, "circumspect-train run"):  # one writer per run directory
        return _train(args, ranks, device, run_dir)


# Fields that say how a run is watched or cut short, not what it computes: a driver may pick a
# run up with other values of them.
_NOT_SETTINGS = ("resume", "progress", "max_minutes")


def train_or_continue(args: Args, fresh: bool = False) -> tuple[Path, str]:
    """:func:`train`, or pick up what an earlier call with the same settings and code
    (:func:`checkpoint.code_fingerprint`) left in the run directory: a finished run is kept,
    a killed one continues from its last checkpoint (what an unbroken run would have given,
    bit for bit). A run of other settings or code there is trained again from the start,
    and so is every run with ``fresh``. ``circumspect-demo`` and ``circumspect-experiment``
    train through this. Returns the run directory and ``"trained"``, ``"continued"`` or
    ``"kept"``."""
    args = with_preset_defaults(args)
    run_dir = Path(args.runs_dir) / run_name(args)
    ckpt_path = run_dir / "checkpoint.pt"
    if fresh or not ckpt_path.is_file():
        return train(args), "trained"
    state = checkpoint.load(ckpt_path)["state"]
    saved, wanted = _settings(state["args"]), _settings(asdict(args))
    changed = [f"{k}: {saved.get(k)!r} there, {wanted.get(k)!r} now" for k in wanted if saved.get(k) != wanted.get(k)]
    if state.get("code") != checkpoint.code_fingerprint():
        changed.append("the code (circumspect or circumspect_train changed since)")
    if changed:
        print(f"{run_dir} is a run of other settings ({'; '.join(changed[:4])}): training again", file=sys.stderr)
        return train(args), "trained"
    if state["update"] >= args.updates and (run_dir / "train_summary.json").is_file():
        return run_dir, "kept"
    return train(dataclasses.replace(args, resume=True)), "continued"


def training_line(how: str, summary: dict[str, Any], seconds: float) -> str:
    """What a driver says of a training run that :func:`train_or_continue` ``how`` handled."""
    rate = summary["episodes_per_s"]
    if how == "kept":
        return (
            f"kept the finished run of {summary['updates']} updates of the same settings and code "
            f"(it trained at {rate:.1f} episodes/s; --no-resume trains again)"
        )
    done = "trained" if how == "trained" else "continued the killed run to"
    return f"{done} {summary['updates']} updates in {seconds:.0f} s ({rate:.1f} episodes/s)"


def _settings(args: dict[str, Any]) -> dict[str, Any]:
    """A run's arguments without :data:`_NOT_SETTINGS`, tuples as lists (as JSON has them)."""
    return {k: v for k, v in json.loads(json.dumps(args)).items() if k not in _NOT_SETTINGS}


def _check_args(args: Args) -> None:
    """Reject arguments no run can start with (after :func:`with_preset_defaults`)."""
    args = with_preset_defaults(args)
    if args.num_envs < 2:
        raise ValueError("num_envs must be at least 2 (batchnorm over the batch of envs)")
    if not 0.0 <= args.ema_decay < 1.0:
        raise ValueError(f"ema_decay must be in [0, 1) (0: no weight average), got {args.ema_decay}")
    if args.updates < 1:
        raise ValueError(f"updates must be at least 1, got {args.updates}")
    groups = env_groups(args)
    if groups < 1 or args.num_envs % groups or args.num_envs // groups < 2:
        raise ValueError(
            f"env_groups must divide num_envs into groups of at least 2 envs (batchnorm), "
            f"got num_envs={args.num_envs}, env_groups={args.env_groups}"
        )
    if args.q_target not in rl.Q_TARGETS:
        raise ValueError(f"unknown q_target {args.q_target!r}; choose one of {rl.Q_TARGETS}")
    streams.check_reward_streams(args.reward_streams)
    if args.peek_frames < 0:
        raise ValueError(f"peek_frames must be >= 0, got {args.peek_frames}")
    if not 0.0 <= args.peek_bootstrap < 1.0:
        raise ValueError(f"peek_bootstrap must be in [0, 1), got {args.peek_bootstrap}")
    if args.peek_window < 0:
        raise ValueError(f"peek_window must be >= 0 (0: every decision), got {args.peek_window}")
    if args.sweep_every < 1:
        raise ValueError(f"sweep_every must be at least 1, got {args.sweep_every}")
    sweep_frames = args.sweep_frames or 0  # an int here (with_preset_defaults)
    if not 0 <= sweep_frames <= args.steps - 1:
        raise ValueError(f"sweep_frames must be in [0, steps - 1 = {args.steps - 1}], got {sweep_frames}")
    if sweep_frames and (args.q_target != "peek" or args.source != "live"):
        raise ValueError(
            "sweep_frames peeks live twin envs beside the peek targets: it needs q_target=peek and source=live"
        )
    if args.q_replay_updates < 0 or args.q_replay_steps < 1 or args.q_replay_batch < 1:
        raise ValueError(
            f"q_replay_updates must be >= 0 and q_replay_steps, q_replay_batch >= 1, got "
            f"{args.q_replay_updates}, {args.q_replay_steps}, {args.q_replay_batch}"
        )
    if args.q_replay_updates and (args.q_target != "peek" or not (args.peek_frames or args.peek_first)):
        raise ValueError(
            "q_replay_updates replays peeked states: it needs q_target=peek and peek_frames >= 1 or peek_first"
        )
    if args.direction_replay_updates < 0 or args.direction_replay_steps < 1 or args.direction_replay_batch < 1:
        raise ValueError(
            f"direction_replay_updates must be >= 0 and direction_replay_steps, direction_replay_batch >= 1, got "
            f"{args.direction_replay_updates}, {args.direction_replay_steps}, {args.direction_replay_batch}"
        )


def env_groups(args: Args) -> int:
    """The env groups a run uses: ``args.env_groups`` on live scenes, 1 on a dataset."""
    return args.env_groups if args.source == "live" else 1


def _train(args: Args, ranks: Rank, device: torch.device, run_dir: Path) -> Path:
    """:func:`train` once the run directory is this process's to write: set-up, then the
    update loop."""
    action_rng = _seed(args, ranks)
    envs = _build_envs(args)
    twins = _sweep_twins(args, envs)
    model = SceneModel(_model_config(args, envs[0])).to(device)
    rig = rig_for(model.config, envs[0], device)
    w_exists = exists_weight(args, model.config)
    optimizer = make_optimizer(model, args)
    replay = _q_replay(args, model)
    direction_replay = (
        rl.Replay(args.direction_replay_updates, DirectionInputs)
        if model.direction is not None and args.direction_replay_updates
        else None
    )
    average = WeightAverage(model, args.ema_decay) if args.ema_decay else None
    start_update = (
        _resume(args, ranks, run_dir, device, model, optimizer, action_rng, replay, average, direction_replay)
        if args.resume
        else 0
    )
    if args.source != "live":
        for _ in range(start_update):  # a resumed run continues after the scenes it has seen
            envs[0].reset()
    net: torch.nn.Module = model
    if ranks.world_size > 1:
        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    run_log = _open_run_dir(args, run_dir, start_update) if ranks.is_main else None

    def save(update: int) -> None:
        _save_checkpoint(args, ranks, run_dir, model, optimizer, action_rng, update, replay, average, direction_replay)

    timer = {"env": 0.0, "env_busy": 0.0, "peek": 0.0, "total": 0.0}
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="env") if len(envs) > 1 else None
    started = time.perf_counter()
    bar = progress_bar(
        range(start_update, args.updates),
        initial=start_update,
        total=args.updates,
        disable=not (args.progress and ranks.is_main),
        desc=run_dir.name,
        dynamic_ncols=True,
    )
    update = start_update
    for update in bar:
        if args.max_minutes is not None and time.perf_counter() - started > 60 * args.max_minutes:
            break
        model.train()
        t_update = time.perf_counter()
        timer_before = dict(timer)
        eps = rl.epsilon(update, args.eps_decay, args.eps_start, args.eps_floor)
        obs_labels = _reset_envs(args, ranks, envs, update, timer)
        swept = twins if twins is not None and update % args.sweep_every == 0 else None
        if swept is not None:  # the same seeds: the same scenes, start views and queries
            _reset_envs(args, ranks, swept, update, timer)
        peek_at = peeked_frames(args, action_rng)
        episode = run_episode(
            net, model, envs, obs_labels, eps, action_rng, device, timer, pool, rig, peek_at,
            args.screen_uv_visible_only, replay is not None, args.peek_bootstrap, swept, args.reward_streams,
        )  # fmt: skip
        losses = _losses(args, episode, w_exists, device)
        loss = losses.supervised + args.q_coef * losses.q
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), args.max_grad_norm)
        optimizer.step()
        if replay is not None and episode.peek_inputs is not None and episode.peek_targets is not None:
            replay.add(episode.peek_inputs, episode.peek_targets)
            _replay_steps(
                args, ranks, model.q_head, model.q_head.score, optimizer, replay, update, device,
                args.q_replay_steps, args.q_replay_batch, 0,
            )  # fmt: skip
        if direction_replay is not None and episode.direction_inputs is not None:
            assert model.direction is not None and episode.direction_targets is not None
            direction_replay.add(episode.direction_inputs, episode.direction_targets)
            _replay_steps(
                args, ranks, model.direction, model.direction, optimizer, direction_replay, update, device,
                args.direction_replay_steps, args.direction_replay_batch, 1,
            )  # fmt: skip
        if average is not None:
            average.update(model)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        dt = time.perf_counter() - t_update
        timer["total"] += dt
        done = update + 1
        if run_log is not None:
            shares = {key: (timer[key] - timer_before[key]) / dt for key in ("env", "env_busy", "peek")}
            run_log.write(done, _scalars(args, ranks, episode, losses, float(grad_norm), eps, done, dt, shares))
        bar.set_postfix(delta=f"{losses.supervised.item():.2f}", q=f"{losses.q.item():.3f}", eps=f"{eps:.3f}")
        if done % args.checkpoint_every == 0 or done == args.updates:
            save(done)
    else:
        update = args.updates
    if update < args.updates:  # stopped by max_minutes
        save(update)
    bar.close()
    if pool is not None:
        pool.shutdown()

    in_sync = _ranks_in_sync(model, ranks)
    if run_log is not None:
        _write_summary(args, ranks, run_dir, envs, device, timer, start_update, update, in_sync)
        run_log.close()
    if ranks.world_size > 1:
        dist.barrier()
        dist.destroy_process_group()
    return run_dir


def _seed(args: Args, ranks: Rank) -> torch.Generator:
    """Seed the global RNGs (the same on every rank: identical initial weights) and return
    this rank's exploration generator (exploration differs per rank)."""
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    return torch.Generator().manual_seed(args.seed * 1000 + ranks.rank)


def _build_envs(args: Args, actions: tuple[int, ...] | None = None) -> list[cs.BatchEnv]:
    """The run's env groups (:func:`env_groups`), ``num_envs / groups`` envs each; with
    ``actions``, twins of them with that action set (``sweep_frames``)."""
    groups = env_groups(args)
    return [
        make_env(
            setup=args.setup,
            num_envs=args.num_envs // groups,
            steps=args.steps,
            resolution=args.resolution,
            min_objects=args.min_objects,
            max_objects=args.max_objects,
            seed=args.seed,
            split="train",
            source=args.source,
            backend=args.backend,
            view_cache=args.view_cache,
            **({} if actions is None else {"actions": actions}),
        )
        for _ in range(groups)
    ]


def _sweep_twins(args: Args, envs: list[cs.BatchEnv]) -> list[cs.BatchEnv] | None:
    """One sweep twin per env group (``sweep_frames``), else None."""
    if not args.sweep_frames:
        return None
    right, _ = largest_moves(envs[0].actions, "sweep_frames")
    return _build_envs(args, sweep_actions(int(envs[0].actions[right]), args.sweep_frames))


def _model_config(args: Args, env: cs.BatchEnv) -> ModelConfig:
    """:func:`model_config_from_args` fitted to ``env``'s actions, views and camera rings."""
    scene_config = env.config
    n_rings = max(1, len(scene_config.elevations_deg))
    config = model_config_from_args(args, env.n_actions, scene_config.n_views, n_rings)
    if config.direction_head:
        if not args.sweep_frames:
            raise ValueError("the direction head learns from the sweep twins: it needs sweep_frames >= 1")
        config = dataclasses.replace(config, direction_moves=largest_moves(env.actions, "the direction head"))
    return config


def _resume(
    args: Args,
    ranks: Rank,
    run_dir: Path,
    device: torch.device,
    model: SceneModel,
    optimizer: torch.optim.Optimizer,
    action_rng: torch.Generator,
    replay: rl.QReplay | None = None,
    average: WeightAverage | None = None,
    direction_replay: rl.Replay | None = None,
) -> int:
    """Load the run's checkpoint into the model, the optimizer, every RNG, the Q and direction
    replays (this rank's states; the last saved rank's where the checkpoint has fewer) and the
    weight average; returns its update."""
    ckpt_path = run_dir / "checkpoint.pt"
    payload = checkpoint.load(ckpt_path, map_location=device)
    checkpoint.load_model_state(model, payload, ckpt_path)
    checkpoint.load_optimizer_state(optimizer, payload, ckpt_path)
    start_update = int(payload["state"]["update"])
    set_rng_states(payload["state"]["rng"][min(ranks.rank, len(payload["state"]["rng"]) - 1)], action_rng)
    for buffer, key in ((replay, "q_replay"), (direction_replay, "direction_replay")):
        if buffer is not None:
            kept = payload["state"].get(key) or [[]]
            buffer.load(kept[min(ranks.rank, len(kept) - 1)])
    if average is not None:
        if not checkpoint.has_average(payload):
            raise checkpoint.CheckpointError(
                f"{ckpt_path} holds no weight average to continue: resume with the run's own --ema-decay "
                f"({payload['state']['args'].get('ema_decay', 0.0)})"
            )
        average.load(payload["average"])
    if ranks.is_main:
        print(f"resuming {run_dir} at update {start_update} of {args.updates}", file=sys.stderr, flush=True)
    return start_update


class RunLog:
    """A run's per-update scalars: TensorBoard and ``metrics.jsonl`` (the main rank's)."""

    def __init__(self, writer: SummaryWriter, metrics_path: Path) -> None:
        self.writer = writer
        self.metrics_path = metrics_path

    def write(self, update: int, scalars: dict[str, float]) -> None:
        for key, value in scalars.items():
            self.writer.add_scalar(key, value, update)
        with self.metrics_path.open("a") as fh:
            fh.write(json.dumps({"update": update, **scalars}) + "\n")

    def close(self) -> None:
        self.writer.close()


def _open_run_dir(args: Args, run_dir: Path, start_update: int) -> RunLog:
    """Prepare the run directory for writing: args.json, TensorBoard (its steps after
    ``start_update`` purged on a resume, its old logs removed otherwise) and metrics.jsonl
    (cut back to ``start_update`` on a resume, emptied otherwise)."""
    metrics_path = run_dir / "metrics.jsonl"
    run_dir.mkdir(parents=True, exist_ok=True)
    if not args.resume:
        # A fresh run under an existing name replaces that run (its checkpoint and
        # metrics are overwritten below): its old TensorBoard logs would show beside the
        # new ones under the same steps.
        for old in run_dir.glob("events.out.tfevents.*"):
            old.unlink()
    (run_dir / "args.json").write_text(json.dumps(asdict(args), indent=2))
    writer = SummaryWriter(str(run_dir), purge_step=start_update if args.resume else None)
    kept = []
    if args.resume and metrics_path.is_file():
        kept = [line for line in metrics_path.read_text().splitlines() if json.loads(line)["update"] <= start_update]
    metrics_path.write_text("".join(line + "\n" for line in kept))
    writer.add_text("args", "\n".join(f"{k}: {v}" for k, v in asdict(args).items()), start_update)
    return RunLog(writer, metrics_path)


def _save_checkpoint(
    args: Args,
    ranks: Rank,
    run_dir: Path,
    model: SceneModel,
    optimizer: torch.optim.Optimizer,
    action_rng: torch.Generator,
    update: int,
    replay: rl.QReplay | None = None,
    average: WeightAverage | None = None,
    direction_replay: rl.Replay | None = None,
) -> None:
    """Write the checkpoint after ``update`` updates, with every rank's RNG states, Q and
    direction replays and the weight average (a collective: every rank calls it; the main
    rank writes)."""
    states: list[Any] = [
        (
            rng_states(action_rng),
            None if replay is None else replay.state(),
            None if direction_replay is None else direction_replay.state(),
        )
    ]
    if ranks.world_size > 1:
        gathered: list[Any] = [None] * ranks.world_size
        dist.all_gather_object(gathered, states[0])
        states = gathered
    replays = [kept for _, kept, _ in states]
    direction_replays = [kept for _, _, kept in states]
    states = [rng for rng, _, _ in states]
    if ranks.is_main:
        state = {
            "update": update,
            "episodes": update * args.num_envs * ranks.world_size,
            "epsilon": rl.epsilon(update, args.eps_decay, args.eps_start, args.eps_floor),
            "rng": states,
            "q_replay": replays if replay is not None else None,
            "direction_replay": direction_replays if direction_replay is not None else None,
            "args": asdict(args),
            "world_size": ranks.world_size,
            "code": checkpoint.code_fingerprint(),
        }
        kept = None if average is None else average.state()
        checkpoint.save(run_dir / "checkpoint.pt", model, model.config, optimizer, state, kept)


def _reset_envs(
    args: Args, ranks: Rank, envs: list[cs.BatchEnv], update: int, timer: dict[str, float]
) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """Start update ``update``'s episodes: every env group on its own scenes (live), or the
    dataset's next batch. The model waits for resets (they are not overlapped), so their
    time counts as both env time and env busy time."""
    t0 = time.perf_counter()
    if args.source == "live":
        groups = len(envs)
        # Group g of rank r is slot r·G + g of G·world_size: every (update, rank, group)
        # gets its own scenes, and with one group this is the rank's seed as before.
        obs_labels = [
            env.reset(seed=scene_seed(args.seed, update, ranks.rank * groups + g, ranks.world_size * groups))
            for g, env in enumerate(envs)
        ]
    else:  # a dataset holds one seed's scenes: walk them in order
        obs_labels = [envs[0].reset()]
    reset_seconds = time.perf_counter() - t0
    timer["env"] += reset_seconds
    timer["env_busy"] += reset_seconds
    return obs_labels


def _q_replay(args: Args, model: SceneModel) -> rl.QReplay | None:
    """The run's Q replay (``q_replay_updates``), None without one."""
    if not args.q_replay_updates:
        return None
    if not (model.q_head.memory and model.q_head.detach):
        raise ValueError("q_replay_updates needs the detached action-conditioned Q head (q_memory and q_detach)")
    return rl.QReplay(args.q_replay_updates)


def _replay_steps(
    args: Args,
    ranks: Rank,
    head: torch.nn.Module,
    score: Any,
    optimizer: torch.optim.Optimizer,
    replay: rl.Replay,
    update: int,
    device: torch.device,
    steps: int,
    batch: int,
    salt: int,
) -> None:
    """Take ``steps`` Adam steps of ``head`` alone on ``batch`` states drawn from ``replay``
    (``score`` maps a drawn batch of inputs to the head's predictions; only ``head`` has
    gradients, so Adam moves nothing else). The draws are seeded by (seed, rank, update,
    ``salt``: one per replay), so a resumed run draws what an unbroken one would; under DDP
    the ranks average the head's gradients."""
    generator = torch.Generator().manual_seed(args.seed * 1_000_003 + ranks.rank * 10_007 + update + salt * 7_919_111)
    params = list(head.parameters())
    for _ in range(steps):
        inputs, targets = replay.sample(batch, generator, device)
        optimizer.zero_grad(set_to_none=True)
        rl.q_loss(score(inputs), targets).backward()
        if ranks.world_size > 1:
            for p in params:
                if p.grad is not None:
                    dist.all_reduce(p.grad)
                    p.grad /= ranks.world_size
        torch.nn.utils.clip_grad_norm_(params, args.max_grad_norm)
        optimizer.step()


def peeked_frames(args: Args, action_rng: torch.Generator) -> frozenset[int]:
    """The frames of this update's episodes whose every action is peeked (``q_target=peek``)."""
    if args.q_target == "peek" and (args.peek_frames or args.peek_first):
        decisions = args.steps - 1
        window = min(args.peek_window, decisions) if args.peek_window else decisions
        if args.peek_first:
            order = 1 + torch.randperm(window - 1, generator=action_rng)[: args.peek_frames]
            return frozenset([0, *(int(i) for i in order)])
        order = torch.randperm(window, generator=action_rng)[: args.peek_frames]
        return frozenset(int(i) for i in order)
    return frozenset()


class Losses(NamedTuple):
    """One update's losses."""

    supervised: torch.Tensor
    """Mean δ, the exists stream weighted, plus the weighted dense loss."""
    q: torch.Tensor
    """The Q loss on ``args.q_target``'s targets."""
    returns: torch.Tensor
    """The Monte-Carlo returns [B, T−1] of the episode's rewards."""


def _losses(args: Args, episode: Episode, w_exists: float, device: torch.device) -> Losses:
    """The supervised and the Q loss of ``episode`` (with graph)."""
    deltas = episode.deltas
    rewarded = deltas if args.reward_streams is None else streams.delta(episode.per_stream, args.reward_streams)
    returns = torch.as_tensor(rl.q_targets(rewarded.detach().T.cpu().numpy(), args.gamma), device=device)
    supervised = deltas.mean() + (w_exists - 1.0) * episode.per_stream["exists"].mean()
    if episode.dense is not None:
        supervised = supervised + args.dense_weight * episode.dense.mean()
    if args.q_target == "peek":
        if episode.peek_q is None or episode.peek_targets is None:
            q_loss = deltas.new_zeros(())
        else:
            q_loss = rl.q_loss(episode.peek_q, episode.peek_targets)
        if episode.sweep_q is not None and episode.sweep_targets is not None:
            q_loss = q_loss + rl.q_loss(episode.sweep_q, episode.sweep_targets)
        if episode.direction is not None:
            if episode.direction_targets is not None:
                q_loss = q_loss + rl.q_loss(episode.direction, episode.direction_targets)
            elif dist.is_available() and dist.is_initialized():
                # An update without sweeps (sweep_every) has no target; under DDP every parameter
                # must still be in the graph.
                q_loss = q_loss + 0.0 * episode.direction.sum()
    elif args.q_target == "advantage":
        q_loss = rl.q_loss(episode.q_taken, rl.advantage_targets(returns))
    else:
        q_loss = rl.q_loss(episode.q_taken, returns)
    return Losses(supervised, q_loss, returns)


def _scalars(
    args: Args,
    ranks: Rank,
    episode: Episode,
    losses: Losses,
    grad_norm: float,
    eps: float,
    done: int,
    dt: float,
    shares: dict[str, float],
) -> dict[str, float]:
    """The scalars logged after update ``done`` (which took ``dt`` seconds, ``shares`` of
    them waiting for envs, envs busy and peeking)."""
    per_stream, deltas, last_frame = episode.per_stream, episode.deltas, episode.metrics
    scalars = {f"losses/{stream}": values.mean().item() for stream, values in per_stream.items()}
    if episode.dense is not None:
        scalars["losses/dense"] = episode.dense.mean().item()
    return scalars | {
        "losses/supervised": losses.supervised.item(),
        "losses/q": losses.q.item(),
        "losses/delta_first_frame": deltas[0].mean().item(),
        "losses/delta_last_frame": deltas[-1].mean().item(),
        "losses/grad_norm": grad_norm,
        "charts/epsilon": eps,
        "charts/episodes": done * args.num_envs * ranks.world_size,
        "charts/return_mean": losses.returns.mean().item(),
        "charts/q_target_corr": q_target_correlation(episode),
        "charts/episodes_per_s": args.num_envs * ranks.world_size / dt,
        "charts/env_time_share": shares["env"],
        "charts/env_busy_share": shares["env_busy"],
        "charts/peek_share": shares["peek"],
        "charts/train_count_acc_last_frame": float(last_frame["count_acc"].mean()),
        "charts/train_exists_acc_last_frame": float(last_frame["exists_acc"].mean()),
        "charts/train_exists_pairs_acc_last_frame": float(last_frame["exists_pairs_acc"].mean()),
    }


def _ranks_in_sync(model: SceneModel, ranks: Rank) -> bool:
    """Whether every rank ends with the same weights (a checksum; a collective)."""
    if ranks.world_size == 1:
        return True
    checksum = torch.stack([p.detach().double().sum() for p in model.parameters()]).sum().reshape(1)
    gathered = [torch.zeros_like(checksum) for _ in range(ranks.world_size)]
    dist.all_gather(gathered, checksum)
    return all(torch.equal(g, gathered[0]) for g in gathered)


def _write_summary(
    args: Args,
    ranks: Rank,
    run_dir: Path,
    envs: list[cs.BatchEnv],
    device: torch.device,
    timer: dict[str, float],
    start_update: int,
    update: int,
    in_sync: bool,
) -> None:
    """train_summary.json: this session's updates, throughput and time shares."""
    episodes = (update - start_update) * args.num_envs * ranks.world_size
    total = timer["total"]
    summary = {
        "updates": update,
        "episodes_this_session": episodes,
        "seconds": total,
        "episodes_per_s": episodes / total if total else 0.0,
        "env_time_share": timer["env"] / total if total else 0.0,
        "env_busy_share": timer["env_busy"] / total if total else 0.0,
        "peek_share": timer["peek"] / total if total else 0.0,
        "env_groups": len(envs),
        "view_cache_hit_share": view_cache_hit_share(envs),
        "world_size": ranks.world_size,
        "ranks_in_sync": in_sync,
        "device": str(device),
    }
    (run_dir / "train_summary.json").write_text(json.dumps(summary, indent=2))


def main(argv: list[str] | None = None) -> None:
    """Console entry point ``circumspect-train``."""
    run_cli(lambda: train(parse(Args, __doc__.splitlines()[0] if __doc__ else "", argv)))


if __name__ == "__main__":
    main()
