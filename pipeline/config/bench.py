"""bench: side-by-side timings."""
from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config.checks import choice, positive
from pipeline.errors import ConfigError


@dataclass
class BenchConfig:
    target: str = "ops"  # ops | groundtruth | train
    sizes: list[int] = field(default_factory=lambda: [2000, 8000, 20000])
    repeats: int = 5
    warmup: int = 1
    with_open3d: bool = True
    with_reference: bool = True
    # target=train, the data loader: training iterations on dataset.store's train clips per batch size
    # and worker count, timed after `warmup` iterations ([] skips this part)
    loader_batches: list[int] = field(default_factory=lambda: [1, 4, 16])
    loader_workers: list[int] = field(default_factory=lambda: [0, 2])
    loader_iterations: int = 20
    device: str = "cpu"  # where the loader part trains (cuda: pinned memory)
    # the ops bench's scale table: one forward frame per size and precision, each in a fresh process (its
    # peak RSS), chunked by chunk_queries above that many fluid particles; [] leaves the table out
    scale_sizes: list[int] = field(default_factory=lambda: [10000, 100000, 1000000])
    scale_repeats: int = 2
    chunk_queries: int = 65536
    # the largest frame sizes and scale_sizes may ask for: 2e9 particles asked for 48 GB before failing
    max_particles: int = 1000000
    output: str = "${paths.reports}/bench"

    def __post_init__(self) -> None:
        choice("bench.target", self.target, ("ops", "groundtruth", "train"))
        positive("bench.repeats", self.repeats)
        positive("bench.scale_repeats", self.scale_repeats)
        positive("bench.max_particles", self.max_particles)
        if not self.sizes or min(self.sizes) < 1:
            raise ConfigError("bench.sizes must list positive particle counts")
        for key in ("sizes", "scale_sizes"):
            over = [n for n in getattr(self, key) if n > self.max_particles]
            if over:
                raise ConfigError(f"bench.{key}={list(getattr(self, key))}: {over} above the limit of "
                                  f"{self.max_particles} particles (bench.max_particles): lower them, or raise "
                                  f"bench.max_particles if this machine has the memory")
        if self.loader_batches and min(self.loader_batches) < 1:
            raise ConfigError(f"bench.loader_batches={list(self.loader_batches)} must list batch sizes >= 1 "
                              f"(or be [] to skip the data loader part)")
        if not self.loader_workers or min(self.loader_workers) < 0:
            raise ConfigError(f"bench.loader_workers={list(self.loader_workers)} must list worker counts >= 0")
        positive("bench.loader_iterations", self.loader_iterations)
        if self.scale_sizes and min(self.scale_sizes) < 1:
            raise ConfigError("bench.scale_sizes must list positive particle counts (or be [] for no scale table)")
        if self.chunk_queries < 0:
            raise ConfigError(f"bench.chunk_queries={self.chunk_queries} must be >= 0 (0: no chunking)")
