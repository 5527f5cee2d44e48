"""model: the network's shape and how it runs."""
from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config.checks import choice, positive
from pipeline.errors import ConfigError
from pipeline.ops.options import ConvOptions, check_antisymmetric

_CONV = ConvOptions()  # the convolution keys' defaults and checks are ConvOptions' own
ANTISYMMETRIC = ("antisymmetric", "antisymmetric_walls")  # model.conv values whose fluid pairs cancel


@dataclass
class ModelConfig:
    """The network's shape: CConvNet takes it. Its convolution keys (kernel_size ... normalize) are ConvOptions'
    fields by name, their defaults ConvOptions' and their checks ConvOptions' (conv_options builds it)."""

    name: str = "cconv"  # cconv | pcnn
    # The last layer (the position correction): the paper's continuous convolution with its dense branch, or
    # DMCF's antisymmetric one (Prantzos & Thuerey 2022) alone, whose pairs cancel, so the correction of a
    # fluid sums to zero (its momentum is conserved); or that one plus a wall term (antisymmetric_walls): a
    # convolution of the walls and a dense branch that act only on particles with a wall in reach, so the
    # walls can push the fluid while a fluid away from them still conserves. A checkpoint keeps its kind.
    conv: str = "cconv"  # cconv | antisymmetric | antisymmetric_walls
    kernel_size: list[int] = field(default_factory=lambda: list(_CONV.kernel_size))
    channels: list[int] = field(default_factory=lambda: [32, 64, 64, 3])
    particle_radius: float = 0.025
    radius_scale: float = 1.5  # filter extent = radius_scale * 6 * particle_radius
    interpolation: str = _CONV.interpolation
    mapping: str = _CONV.mapping
    align_corners: bool = _CONV.align_corners
    window: str = _CONV.window
    normalize: bool = _CONV.normalize
    use_viscosity: bool = False
    # the frame interval as an input feature (dt / 0.02 s, 1 at the paper's 50 Hz), so that one network steps
    # at several intervals: trained on clips at several frame strides (train.frame_strides) of a store with a
    # high frame rate, it can split a fast frame into sub-steps (rollout.substep_fraction)
    time_step_input: bool = False
    pcnn_hidden: int = 32
    # How inference runs, not what was learned (RUNTIME_KEYS: a checkpoint's stored values give way to the
    # command line's). bf16: the convolutions' GEMMs on bf16 operands, fp32 accumulation (fp32 where the CPU
    # has no native bf16); training refuses it. chunk_queries > 0: a frame of more fluid particles than that
    # runs search, geometry and convolution per chunk of that many, so its pairs never all exist at once
    # (large frames; the same bits as the whole frame); 0: always the whole frame.
    precision: str = "fp32"  # fp32 | bf16
    chunk_queries: int = 0

    def __post_init__(self) -> None:
        choice("model.name", self.name, ("cconv", "pcnn"))
        choice("model.precision", self.precision, ("fp32", "bf16"))
        if self.chunk_queries < 0:
            raise ConfigError(f"model.chunk_queries={self.chunk_queries} must be >= 0 (0: no chunking)")
        choice("model.conv", self.conv, ("cconv", *ANTISYMMETRIC))
        options = self.conv_options()
        if self.conv in ANTISYMMETRIC:
            if self.name != "cconv":
                raise ConfigError(f"model.conv={self.conv} is a layer of the continuous-convolution network; "
                                  f"model.name={self.name} has none (use model.name=cconv)")
            try:
                check_antisymmetric(options)
            except ValueError as e:
                raise ConfigError(f"model.conv={self.conv}: model.{e}") from None
        if len(self.channels) != 4 or min(self.channels) < 1 or self.channels[-1] != 3:
            raise ConfigError(f"model.channels={self.channels} must be four widths >= 1 ending in 3")
        positive("model.particle_radius", self.particle_radius)
        positive("model.radius_scale", self.radius_scale)

    RUNTIME_KEYS = ("precision", "chunk_queries")

    def conv_options(self) -> ConvOptions:
        """The convolution options these keys name; a bad one is a ConfigError naming its model.* key."""
        try:
            return ConvOptions(**{f: getattr(self, f) for f in _CONV.__dataclass_fields__})
        except (TypeError, ValueError) as e:
            raise ConfigError(f"model.{e}") from None

    @property
    def extent(self) -> float:
        """Filter ball diameter: 1.5 * 6 * r = 0.225 m for the paper's network."""
        return self.radius_scale * 6 * self.particle_radius
