"""train: the training recipe (conf/train/paper.yaml is these defaults, cpu.yaml the CPU recipe)."""
from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config.checks import choice, positive
from pipeline.errors import ConfigError


@dataclass
class TrainConfig:
    iterations: int = 50000
    batch_size: int = 16
    lr: float = 1e-3
    adam_eps: float = 1e-6
    # reference (halvings from half-way, ends 3.125e-5) | paper (one more halving, 1.56e-5) | cosine (to 3.125e-5)
    lr_schedule: str = "reference"
    loss_gamma: float = 0.5
    neighbor_scale: float = 40.0
    naive_loss: bool = False
    position_gradients: bool = True
    # learned steps per training clip, each from the last one's prediction, the loss the mean over all of
    # them (the paper's 2); a clip then spans horizon + 1 frames
    horizon: int = 2
    # frames between a clip's steps, one drawn per clip from this list: [1] steps at the store's frame
    # interval (the paper); [1, 2, 4] on a 200-Hz store trains steps of 5, 10 and 20 ms (needs
    # model.time_step_input=true, so the network knows which)
    frame_strides: list[int] = field(default_factory=lambda: [1])
    # m: GNS input noise (pipeline/train/noise.py): each clip's x^n moved by delta and v^n by delta / dt,
    # delta ~ N(0, input_noise^2) per particle and axis, its targets by delta; 0: the paper's clean inputs
    input_noise: float = 0.0
    checkpoint_every: int = 1000
    validate_every: int = 1000
    validate_clips: int = 32  # validation clips, spread over the valid split (the time-to-accuracy curve)
    shuffle_buffer: int = 512
    seed: int = 0
    device: str = "cpu"
    # processes loading batches while the main one trains (0: it loads them itself); any number gives the
    # same clips in the same order, so a run resumes with another
    num_workers: int = 0
    # a rerun finding last.pt: auto (resume if the config differs only in keys safe to change, else refuse),
    # changed (resume with the new values), never (move the old files aside and start afresh)
    resume: str = "auto"

    def __post_init__(self) -> None:
        choice("train.lr_schedule", self.lr_schedule, ("reference", "paper", "cosine"))
        choice("train.resume", self.resume, ("auto", "changed", "never"))
        for key in ("iterations", "batch_size", "lr", "adam_eps", "loss_gamma", "neighbor_scale",
                    "checkpoint_every", "validate_every", "validate_clips", "shuffle_buffer", "horizon"):
            positive(f"train.{key}", getattr(self, key))
        positive("train.input_noise", self.input_noise, strict=False)
        if not self.frame_strides or len(set(self.frame_strides)) != len(self.frame_strides):
            raise ConfigError(f"train.frame_strides={list(self.frame_strides)} must list distinct strides >= 1, "
                              f"e.g. [1] (the store's frame interval) or [1, 2, 4]")
        for stride in self.frame_strides:
            positive("train.frame_strides", stride)
        positive("train.num_workers", self.num_workers, strict=False)
