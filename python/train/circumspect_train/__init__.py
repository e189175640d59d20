"""PyTorch training and evaluation of circumspect's active scene-understanding agent.

``model`` (the CNN-LSTM and its heads), ``streams`` (losses per question stream and δ),
``rl`` (ε-greedy and Q targets), ``train``, ``evaluate``, ``plots`` and ``demo`` each hold
one step of the method; ``envs`` builds the environment and ``checkpoint`` saves and loads.
``data`` is a ``torch.utils.data.IterableDataset`` of a dump's (or live) frames for users'
own models, ``record`` writes evaluation episodes as MCAP files for Foxglove, and
``output_lock`` keeps one writer per run directory and evaluation output. ``numerics`` pins
torch's CPU kernels, on import and before torch loads, so that a seed gives the same numbers
on any x86-64 CPU with AVX2.
"""

from circumspect_train import numerics

numerics.pin()

from circumspect_train.checkpoint import CheckpointError  # noqa: E402  (after the pins, which must precede torch)

__all__ = ["CheckpointError"]
__version__ = "0.1.0"
