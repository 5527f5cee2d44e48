"""The training loop of `lfcc train` (reference-notes §4) on the zarr store.

Loss of eqs. 16-17 over train.horizon steps (pipeline.model.loss; the paper's two), optionally on inputs with
GNS training noise (pipeline.train.noise, train.input_noise), Adam with the step schedule,
batches of scenes with different particle counts (a list), random rotation about y.
Batches come through a DataLoader with train.num_workers workers (pipeline.train.batches): the
same clips in the same order for any number; the share of wall time spent waiting for them is
logged (data_wait_fraction) and printed at the end. Checkpoints (pipeline.model.checkpoint) are
written every train.checkpoint_every iterations and a rerun resumes from the last one with the same schedule, if its config differs only in
keys safe to change (train.resume says what else to do). A checkpoint is written only when its
weights and their loss are finite, and a non-finite loss or weights stop training, keeping the
last good checkpoint. Under torchrun every rank trains on its own share of the clips and
gradients are averaged (gloo on CPU, nccl on GPU).
"""
from __future__ import annotations

import math
import os
import time
from pathlib import Path

import torch
import torch.distributed as dist
from omegaconf import OmegaConf
from tqdm import tqdm

from pipeline.config import ModelConfig
from pipeline.dotted import flatten
from pipeline.errors import ConfigError, StageFailed, UserInputError
from pipeline.metrics import mean_distance_mm
from pipeline.model.factory import build_model, torch_device
from pipeline.model.integrate import clip_steps
from pipeline.model.loss import batch_loss
from pipeline.paths import model_dir
from pipeline.store.dataset import ClipDataset
from pipeline.store.zarr_store import Store
from pipeline.train.batches import Batches, to_device
from pipeline.train.noise import noise_generator, with_input_noise
from pipeline.model.checkpoint import CheckpointError, load_checkpoint, load_weights, save_checkpoint, save_weights
from pipeline.train.progress import Clock, Curve, cores_used, duration, expected_seconds, load1

# config keys a resumed run may change without train.resume=changed: they do not change what is learned
# (train.num_workers changes who reads the clips, not which; stage: a key only old checkpoints carry;
# the model's inference-only keys, ModelConfig.RUNTIME_KEYS)
SAFE_TO_CHANGE = ("train.iterations", "train.checkpoint_every", "train.validate_every", "train.device",
                  "train.num_workers", "train.resume", "train.validate_clips", "tracking", "paths", "stage",
                  *(f"model.{key}" for key in ModelConfig.RUNTIME_KEYS))


def lr_factor(iteration: int, total: int, schedule: str) -> float:
    """x1 until half-way, then halved at 50/60/70/80/90 % (reference: 5 halvings; paper: 6); cosine: from
    x1 down to the reference's final x1/32 along half a cosine over the run."""
    if schedule == "cosine":
        final = 0.5 ** 5
        return final + (1 - final) * 0.5 * (1 + math.cos(math.pi * min(iteration / total, 1.0)))
    marks = [0.5, 0.6, 0.7, 0.8, 0.9] + ([0.95] if schedule == "paper" else [])
    return 0.5 ** sum(iteration >= m * total for m in marks)


# keys added after checkpoints were first written, with the value that trains as those checkpoints did: a
# checkpoint without the key resumes under that value
ADDED_KEYS = {"train.frame_strides": [1], "model.time_step_input": False}


def changed_keys(old_yaml: str, cfg) -> list[str]:
    """Keys whose value differs between a checkpoint's config and cfg, leaving out those safe to change."""
    old = ADDED_KEYS | flatten(OmegaConf.to_container(OmegaConf.create(old_yaml or "{}")))
    new = flatten(OmegaConf.to_container(cfg, resolve=True))
    missing = object()
    return sorted(k for k in old.keys() | new.keys() if old.get(k, missing) != new.get(k, missing)
                  and not any(k == s or k.startswith(f"{s}.") for s in SAFE_TO_CHANGE))


def set_aside(ckdir: Path) -> Path:
    """train.resume=never: move a run's checkpoints into previous-<time>/ (kept, out of the way)."""
    kept = ckdir / time.strftime("previous-%Y%m%d-%H%M%S")
    kept.mkdir()
    for name in ("last.pt", "model.pt"):
        if (ckdir / name).exists():
            os.replace(ckdir / name, kept / name)
    return kept


def resume(last: Path, cfg, model, opt, sched, rank: int = 0, fingerprint: str | None = None) -> dict:
    """Load last.pt into model, optimiser and scheduler as train.resume says; the state resumed from, or {}.
    A checkpoint trained on other data under the same store path (its fingerprint differs) resumes only
    with train.resume=changed."""
    t = cfg.train
    if t.resume == "never" or not last.exists():
        if t.resume == "never" and rank == 0 and last.exists():  # rank 0 alone moves files
            print(f"lfcc train: train.resume=never: the earlier checkpoints moved to {set_aside(last.parent)}")
        return {}
    afresh = "start afresh with train.resume=never (the old files are kept)"
    try:
        state = load_checkpoint(last)
    except CheckpointError as err:
        raise CheckpointError(f"{err}; {afresh}") from None
    if not isinstance(state.get("config"), str):
        raise CheckpointError(f"{last}: checkpoint lacks its training config; {afresh}")
    changed = changed_keys(state["config"], cfg)
    trained_on = state.get("data_fingerprint")
    if trained_on not in (None, fingerprint) and t.resume != "changed":
        raise UserInputError(f"{last} was trained on other data than {cfg.dataset.store} holds now (its train "
                             f"split's content changed: fingerprint {trained_on}, now {fingerprint}): resume on "
                             f"the new data (train.resume=changed), {afresh}, or name a new run "
                             f"(tracking.run_name=...)")
    if changed and t.resume != "changed":
        named = ", ".join(changed[:8]) + (f" and {len(changed) - 8} more" if len(changed) > 8 else "")
        raise UserInputError(f"{last} was trained with a different config (changed: {named}): resume it with "
                             f"the new values (train.resume=changed), {afresh}, or name a new run "
                             f"(tracking.run_name=...)")
    load_weights(model, state["model"], last)
    try:
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{last}: its optimiser, scheduler or RNG state does not fit ({type(err).__name__}: "
                              f"{err}); {afresh}") from None
    if changed:  # the new learning rate applies from here on, on the same schedule
        sched.base_lrs = [t.lr] * len(opt.param_groups)
        for g in opt.param_groups:
            g["initial_lr"], g["eps"] = t.lr, t.adam_eps
            g["lr"] = t.lr * lr_factor(state["iteration"], t.iterations, t.lr_schedule)
        if rank == 0:
            print(f"lfcc train: train.resume=changed: resuming with new {', '.join(changed)}")
    return state


def divergence(model, batch: list[dict], tcfg) -> str | None:
    """Why the current weights must not become a checkpoint (non-finite, or a non-finite loss), or None."""
    if not all(bool(torch.isfinite(p).all()) for p in model.parameters()):
        return "the weights became non-finite"
    with torch.no_grad():
        loss = batch_loss(model, batch, tcfg)
    return None if bool(torch.isfinite(loss)) else "the updated weights give a non-finite loss"


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


@torch.no_grad()
def validation_errors(model, dataset: ClipDataset, device, limit: int = 32) -> dict[str, float]:
    """Mean n+1 / n+2 particle distance in mm on up to `limit` validation clips spread over the split."""
    errs = [[], []]
    for index in dataset.spread(limit):
        s = to_device(dataset[(index, None)], device)
        predicted = clip_steps(model, s)
        if len(predicted) < 2:  # step 1 diverged: no step 2 from non-finite positions
            errs[0].append(math.inf)
            errs[1].append(math.inf)
            continue
        errs[0].append(mean_distance_mm(predicted[0][0], s["pos1"]))
        errs[1].append(mean_distance_mm(predicted[1][0], s["pos2"]))
    return {"valid_n1_mm": sum(errs[0]) / len(errs[0]), "valid_n2_mm": sum(errs[1]) / len(errs[1])} if errs[0] else {}


def measured_iteration_s(model, data: ClipDataset, tcfg, device) -> float:
    """Seconds one iteration should take on this machine: a forward and backward pass on a batch of
    clips spread over the split (after one untimed pass), scaled to the split's mean particle count.
    Gradients are dropped, so the run trains as if it had not been measured."""
    picked = [data.clips[i] for i in data.spread(tcfg.batch_size)]
    batch = [to_device(data.sample(w), device) for w in picked]

    def one_pass() -> None:
        batch_loss(model, batch, tcfg).backward()
        model.zero_grad(set_to_none=True)

    one_pass()  # first calls pay for allocation and lazy set-up
    t0 = time.perf_counter()
    one_pass()
    seconds = (time.perf_counter() - t0) * tcfg.batch_size / len(batch)
    return seconds * data.mean_particles() / (sum(data.particles[w.scene_id] for w in picked) / len(picked))


def announce(model, data: ClipDataset, valid: ClipDataset | None, tcfg, start: int, device, world: int) -> float:
    """Print, before the first iteration, how long the run expects to take; the expected seconds."""
    iteration_s = measured_iteration_s(model, data, tcfg, device)
    validation_s = 0.0
    if valid is not None:
        t0 = time.perf_counter()
        validation_errors(model, valid, device, limit=1)
        validation_s = (time.perf_counter() - t0) * len(valid.spread(tcfg.validate_clips))
    expected = expected_seconds(iteration_s, validation_s, start, tcfg.iterations, tcfg.validate_every)
    print(f"lfcc train: {tcfg.iterations - start:,} iterations at batch {tcfg.batch_size} on "
          f"{data.mean_particles():,.0f} fluid particles a clip: expect about {duration(expected)} on "
          f"{cores_used(world)} core(s) ({iteration_s:.2f} s an iteration, measured now; load {load1()})", flush=True)
    return expected


def check_radius(cfg) -> None:
    """The network's particle radius must be the data's: refused before anything is trained."""
    other = Store(cfg.dataset.store).other_radii("train", cfg.model.particle_radius)
    if other:
        raise ConfigError(f"model.particle_radius={cfg.model.particle_radius:g}, but the train scenes of "
                          f"{cfg.dataset.store} have particle radius {', '.join(f'{r:g}' for r in other)} (an "
                          f"imported data set's is its dx / 2): set model.particle_radius={other[0]:g}")


def check_strides(cfg) -> None:
    """Steps of an interval other than the store's need a network told which one it takes: refused before
    anything is trained."""
    if list(cfg.train.frame_strides) != [1] and not cfg.model.time_step_input:
        raise ConfigError(f"train.frame_strides={list(cfg.train.frame_strides)} trains steps of an interval other than "
                          f"the store's frame interval, but this network does not take its time step as an input: set "
                          f"model.time_step_input=true, or train.frame_strides=[1]")


def train(cfg, run) -> Path:
    t = cfg.train
    rank, world = _distributed()
    device = torch_device(t.device)
    if cfg.model.precision != "fp32":  # bf16 applies have no backward (csrc/cconv/cconv.h)
        raise ConfigError(f"model.precision={cfg.model.precision} is for eval, rollout and sweeps: train with "
                          "model.precision=fp32 (the default) and pass model.precision=bf16 to those")
    check_strides(cfg)
    check_radius(cfg)
    torch.manual_seed(t.seed)
    model = build_model(cfg.model).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=t.lr, eps=t.adam_eps)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: lr_factor(i, t.iterations, t.lr_schedule))
    data = ClipDataset(cfg.dataset.store, "train", frames=t.horizon + 1, shuffle_buffer=t.shuffle_buffer,
                       seed=t.seed, shard=(rank, world), strides=tuple(t.frame_strides))
    ckdir = model_dir(cfg)
    last = ckdir / "last.pt"
    fingerprint = data.fingerprint()
    state = resume(last, cfg, model, opt, sched, rank, fingerprint)
    start, epoch, taken = (state["iteration"], state["epoch"], state["taken"]) if state else (0, 0, 0)
    if state and rank == 0:
        print(f"lfcc train: resuming from {last} at iteration {start}")
    try:
        # at the longest stride: the interval a rollout steps at, so curves of 50-Hz and faster stores compare
        valid = ClipDataset(cfg.dataset.store, "valid", rotate=False, shuffle_buffer=1,
                            strides=(max(t.frame_strides),))
    except ValueError:
        valid = None
    if rank == 0 and start < t.iterations:
        run.log_metrics({"expected_seconds": announce(model, data, valid, t, start, device, world)}, step=start)
    curve = Curve(ckdir / "curve.csv", start) if rank == 0 else None
    clock, losses = Clock(state.get("wall_seconds", 0.0) if state else 0.0), []

    def progress() -> dict:  # what a checkpoint carries beyond the training state
        return {"wall_seconds": clock.seconds(), "data_fingerprint": fingerprint}

    curve_metrics = ("valid_n1_mm", "valid_n2_mm", "wall_s", "core_hours")
    for row in curve.rows if curve else []:  # a resumed piece's run holds the whole curve, as the model's run
        run.log_metrics({k: float(row[k]) for k in curve_metrics}, step=int(row["iteration"]))

    def record(iteration: int) -> None:  # one point of the time-to-accuracy curve: MLflow and curve.csv
        wall = clock.seconds()
        row = {"iteration": iteration, "samples": iteration * t.batch_size * world, "wall_s": round(wall, 1),
               "core_hours": round(wall * cores_used(world) / 3600, 4),
               **validation_errors(model, valid, device, t.validate_clips),
               "loss": sum(losses) / len(losses) if losses else math.nan, "lr": sched.get_last_lr()[0], "load1": load1()}
        losses.clear()
        run.log_metrics({k: row[k] for k in curve_metrics}, step=iteration)
        curve.add(row)

    with Batches(data, t.batch_size, epoch, taken, t.num_workers, device) as batches:
        bar = tqdm(total=t.iterations, initial=start, desc="train", unit="it", disable=rank != 0)
        t0, done = time.perf_counter(), 0
        for it in range(start, t.iterations):
            batch = batches.next()
            if t.input_noise:  # the paper's clean inputs draw nothing
                batch = with_input_noise(batch, t.input_noise, noise_generator(t.seed, it, rank))
            opt.zero_grad(set_to_none=True)
            loss = batch_loss(model, batch, t)
            value = float(loss.detach())
            if not torch.isfinite(loss):
                run.log_metric("nonfinite_at", it)
                raise StageFailed(f"non-finite loss ({value}) at iteration {it}; stopping. {_kept(last)}")
            loss.backward()
            if world > 1:
                for p in model.parameters():
                    if p.grad is not None:
                        dist.all_reduce(p.grad)
                        p.grad /= world
            opt.step()
            sched.step()
            done += 1
            losses.append(value)
            elapsed = time.perf_counter() - t0
            run.log_metrics({"loss": value, "lr": sched.get_last_lr()[0], "it_per_s": done / elapsed,
                             "data_wait_fraction": batches.wait_s / elapsed}, step=it + 1)
            bar.set_postfix(loss=f"{value:.4f}", lr=f"{sched.get_last_lr()[0]:.2e}")
            bar.update(1)
            validate = rank == 0 and valid is not None and (it + 1) % t.validate_every == 0
            keep = rank == 0 and ((it + 1) % t.checkpoint_every == 0 or it + 1 == t.iterations)
            if (validate or keep) and (problem := divergence(model, batch, t)):
                run.log_metric("nonfinite_at", it + 1)
                raise StageFailed(f"{problem} after iteration {it + 1} (lower train.lr?); stopping. {_kept(last)}")
            if validate:
                record(it + 1)
            if keep:
                save_checkpoint(last, model, opt, sched, it + 1, batches, cfg, run.run_id, progress())
        bar.close()
    final = ckdir / "model.pt"
    if rank == 0:
        if done:
            print(_summary(done, time.perf_counter() - t0, batches.wait_s, t.num_workers))
        if not last.exists():
            save_checkpoint(last, model, opt, sched, t.iterations, batches, cfg, run.run_id, progress())
        save_weights(final, model)
        if valid is not None and (not curve.rows or int(curve.rows[-1]["iteration"]) != t.iterations):
            record(t.iterations)
        if valid is not None:
            run.log_artifact(curve.path, "curve")
        run.log_artifact(last, "checkpoints")
        run.log_artifact(final, "model")
    if world > 1:
        dist.barrier()
    return final


def _summary(done: int, elapsed: float, wait_s: float, workers: int) -> str:
    return (f"lfcc train: {done} iterations in {elapsed:.1f} s ({done / elapsed:.2f} it/s), "
            f"{100 * wait_s / elapsed:.0f} % of it waiting for data (train.num_workers={workers})")


def _kept(last: Path) -> str:
    return f"Last good checkpoint: {last if last.exists() else 'none written yet'}"
