"""Export and import LagrangeBench HDF5 (`lfcc data export` / `lfcc data import`); docs/store-format.md.

Layout, as LagrangeBench's H5Dataset and case setup read it: <dir>/{train,valid,test}.h5, one
group per trajectory ("00000", ...) with `position` [T, N, 3] (fluid, then wall particles
repeated in every frame, then any padding) and `particle_type` [N] (its NodeType: 0 fluid,
1 wall, -1 padding), and metadata.json with every key its loader, case setup and metrics read.
Positions are shifted by one common offset into [0, L) (its neighbour grid assumes so).
Import checks the data set, each file and each trajectory before anything enters the store
(metadata, HDF5, datasets present, shapes that agree, finite values, a size that fits in
memory, dt > 0) and raises an error naming the file, the trajectory and the problem.
lfcc adds what the format lacks, so a round trip loses nothing: `lfcc_position` and
`lfcc_boundary_points` (unshifted: the shift rounds), `lfcc_velocity`, `lfcc_density`,
`lfcc_boundary_normals` and the scene attributes as JSON. Only this module imports h5py.
"""
from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from omegaconf import OmegaConf

from pipeline.config import DatasetConfig
from pipeline.config.checks import finite_number
from pipeline.errors import UserInputError
from pipeline.paths import atomic_file, atomic_write_text, safe_name
from pipeline.scenes import containers
from pipeline.scenes import spec as scene_spec
from pipeline.scenes.world import GRAVITY
from pipeline.store.zarr_store import STATIC, TRAJECTORIES, Store, StoreError, step_constants

PAD, FLUID, WALL, MOVING_WALL = -1, 0, 1, 2  # LagrangeBench's NodeType values
SPLITS = ("train", "valid", "test")
SHARED = 0o644  # LagrangeBench users read the files
WALLS_TOTAL = "walls_total"  # scene attribute: the container's wall particles where the store holds fewer


class InterchangeError(StoreError):
    """A data set that LagrangeBench or lfcc cannot represent; the message says what and how to fix it."""


def connectivity_radius(dx: float) -> float:
    """LagrangeBench's default_connectivity_radius: 1.45 dx to two significant digits, as its generator."""
    return float(f"{1.45 * dx:.2g}")


def displacement_moments(fluid: np.ndarray) -> np.ndarray:
    """One trajectory's [4, 3] means of v, v^2, a, a^2 in per-frame displacement units (v = x[t+1] - x[t])."""
    vel = np.diff(fluid.astype(np.float64), axis=0)
    acc = np.diff(vel, axis=0)
    return np.stack([vel.mean((0, 1)), (vel ** 2).mean((0, 1)), acc.mean((0, 1)), (acc ** 2).mean((0, 1))])


def displacement_statistics(moments: list[np.ndarray]) -> dict[str, list[float]]:
    """vel/acc mean and std as LagrangeBench's generator computes them: the mean over trajectories of
    each trajectory's mean, and of each trajectory's mean squared deviation from that mean; 1 for stds < 1e-7."""
    m = np.stack(moments)
    vel_mean, acc_mean = m[:, 0].mean(0), m[:, 2].mean(0)
    vel_var = (m[:, 1] - 2 * vel_mean * m[:, 0] + vel_mean ** 2).mean(0)
    acc_var = (m[:, 3] - 2 * acc_mean * m[:, 2] + acc_mean ** 2).mean(0)
    vel_std, acc_std = (np.where(np.sqrt(np.maximum(v, 0)) < 1e-7, 1.0, np.sqrt(np.maximum(v, 0)))
                        for v in (vel_var, acc_var))
    return {"vel_mean": vel_mean.tolist(), "vel_std": vel_std.tolist(), "acc_mean": acc_mean.tolist(),
            "acc_std": acc_std.tolist()}


def reachable(fluid: np.ndarray, walls: np.ndarray, radius: float) -> np.ndarray:
    """Which wall particles lie within `radius` of the fluid in some frame (the band its neighbour lists see)."""
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(fluid.reshape(-1, 3)).query(walls, distance_upper_bound=radius)
    return np.isfinite(distance)


def solver_substeps(attrs: dict, fps: float) -> tuple[float, int]:
    """LagrangeBench's (dt, write_every): the fixed solver step and steps per frame, else (1 / fps, 1)."""
    solver = attrs.get("solver", {})
    if solver.get("time_step") == "fixed":
        per_frame = 1.0 / (fps * solver["dt"])
        if abs(per_frame - round(per_frame)) < 1e-6:
            return float(solver["dt"]), int(round(per_frame))
    return 1.0 / fps, 1


@dataclass
class PadLattice:
    """Where padding goes: layers of a lattice beyond the data in +x, `spacing` (two neighbour radii) apart,
    so that no pad is anyone's neighbour and a cell list holds about one per cell."""
    data_upper: np.ndarray  # the data's upper bounds
    spacing: float

    @property
    def per_layer(self) -> tuple[int, int]:
        return tuple(max(1, int(u // self.spacing)) for u in self.data_upper[1:])

    def points(self, count: int) -> np.ndarray:
        ny, nz = self.per_layer
        k = np.arange(count)
        return self.spacing * np.stack([self.data_upper[0] / self.spacing + 1 + k // (ny * nz),
                                        0.5 + (k // nz) % ny, 0.5 + k % nz], 1)

    def upper(self, most: int) -> np.ndarray:
        """The bounds' upper corner with room for `most` pads."""
        layers = -(-most // math.prod(self.per_layer))
        return self.data_upper + [self.spacing * (layers + 1) if layers else 0.0, 0.0, 0.0]


@dataclass
class Summary:
    """What export needs to know of one scene before writing it: its wall selection and extent."""
    scene_id: str
    split: str
    frames: int
    walls: np.ndarray  # bool [M]: the wall particles exported (of the store's M)
    walls_total: int  # of the scene's container: M, or more where the store holds an imported trimmed export
    low: np.ndarray
    high: np.ndarray
    count: int  # fluid + exported walls


def _one(values: dict, what: str):
    if len(set(values.values())) > 1:
        shown = ", ".join(f"{sid}: {v}" for sid, v in list(values.items())[:4])
        raise InterchangeError(f"LagrangeBench's metadata.json holds one {what}, but the scenes differ ({shown}): "
                               "export a store whose scenes share it")
    return next(iter(values.values()))


def _summarise(store: Store, split: str, sid: str, radius: float, walls: str) -> Summary:
    g = store.open_scene(sid)
    fluid, box = store.read_array(g, sid, "positions"), store.read_array(g, sid, "boundary_points")
    if len(fluid) < 3:
        raise InterchangeError(f"scene {sid} has {len(fluid)} frames; LagrangeBench needs at least 3")
    keep = reachable(fluid, box, radius) if walls == "reachable" else np.ones(len(box), bool)
    points = np.concatenate([fluid.reshape(-1, 3), box[keep]])
    return Summary(sid, split, len(fluid), keep, int(g.attrs.get(WALLS_TOTAL, len(box))),
                   points.min(0).astype(np.float64), points.max(0).astype(np.float64), fluid.shape[1] + int(keep.sum()))


def export_h5(store: Store, out_dir: Path, pad: bool = True, walls: str = "reachable") -> list[Path]:
    """The store as a LagrangeBench data set in out_dir; `pad` pads every trajectory to num_particles_max
    (its trainer reuses the training split's neighbour list on the validation split), walls="reachable"
    keeps only the wall particles the fluid comes within a neighbour radius of."""
    if out_dir.exists() and not out_dir.is_dir():
        raise InterchangeError(f"{out_dir} is a file, not a folder: set dataset.interchange to a folder to export "
                               "into")
    scenes = [(split, sid) for split in SPLITS for sid in store.scenes(split)]
    if not scenes:
        raise InterchangeError(f"{store.path} has no complete scenes to export")
    attrs = {sid: dict(store.open_scene(sid).attrs) for _, sid in scenes}
    fps = _one({sid: float(a["fps"]) for sid, a in attrs.items()}, "frame rate")
    dx = 2 * _one({sid: float(a["spec"]["particle_radius"]) for sid, a in attrs.items()}, "particle radius")
    gravity = _one({sid: step_constants(a, sid)[1] for sid, a in attrs.items()}, "gravity")
    dt, write_every = _one({sid: solver_substeps(a, fps) for sid, a in attrs.items()}, "solver step")
    radius = connectivity_radius(dx)
    summaries = [_summarise(store, split, sid, radius, walls) for split, sid in scenes]
    frames = {split: _one({s.scene_id: s.frames for s in summaries if s.split == split},
                          f"{split} sequence length (LagrangeBench reads it from the first trajectory)")
              for split in {s.split for s in summaries}}
    # one shift for every trajectory: all particles at least one neighbour radius inside [0, L)
    low, high = np.min([s.low for s in summaries], 0), np.max([s.high for s in summaries], 0)
    offset = radius - low
    upper = high + offset + radius
    most = max(s.count for s in summaries)
    lattice = PadLattice(upper, 2 * radius) if pad else None
    if lattice:
        upper = lattice.upper(most - min(s.count for s in summaries))
    meta = {"case": "LFCC", "solver": "DFSPH (SPlisHSPlasH)", "dim": 3, "dx": dx, "dt": dt,
            "write_every": write_every, "t_end": (frames.get("train", max(frames.values())) - 1) / fps,
            "g_ext_magnitude": float(np.linalg.norm(gravity)),
            "periodic_boundary_conditions": [False, False, False],
            "bounds": [[0.0, float(u)] for u in upper],
            "default_connectivity_radius": radius,
            "num_particles_max": most,
            **{f"sequence_length_{split}": frames[split] - 1 for split in ("train", "test") if split in frames},
            **{f"num_trajs_{split}": sum(s.split == split for s in summaries) for split in SPLITS},
            "particle_types": {"pad": PAD, "fluid": FLUID, "solid_wall": WALL},
            "lfcc_offset": offset.tolist(), "lfcc_gravity": list(gravity), "lfcc_pad": pad, "lfcc_walls": walls,
            "lfcc_walls_kept": sum(int(s.walls.sum()) for s in summaries),
            "lfcc_walls_total": sum(s.walls_total for s in summaries)}
    # metadata.json goes first and comes back last, so an export killed or failed midway is visibly incomplete
    # (LagrangeBench cannot load it) rather than new files beside the last export's statistics
    (out_dir / "metadata.json").unlink(missing_ok=True)
    written, moments = [], []
    for split in SPLITS:
        mine = [s for s in summaries if s.split == split]
        if not mine:
            (out_dir / f"{split}.h5").unlink(missing_ok=True)  # the last export's: this store has no such split
            continue
        path = out_dir / f"{split}.h5"
        with atomic_file(path, SHARED) as tmp, h5py.File(tmp, "w") as f:
            for k, s in enumerate(mine):
                pads = lattice.points(most - s.count) if lattice else np.zeros((0, 3))
                moments.append(_write_trajectory(f.create_group(f"{k:05d}"), store, s, offset, pads))
        written.append(path)
    meta |= displacement_statistics(moments)
    atomic_write_text(out_dir / "metadata.json", json.dumps(meta, indent=1), mode=SHARED)
    return written


# The run LagrangeBench 0.0.1's own main.py does on the export: `python main.py -c <export>/lagrangebench.yaml`
# from its repository (its NestedLoader reads `extends` under ./configs). Case, neighbour radius and bounds are
# the metadata's (0.0.1 has no config key for them); what its defaults.yaml gets wrong for this data set is set.
QUICK_STEPS = 100  # lagrangebench_quick.yaml: a smoke run


def write_lagrangebench_configs(out_dir: Path) -> list[Path]:
    """Beside an export's metadata.json, the LagrangeBench configs that run on it (lagrangebench_configs)."""
    meta = json.loads((out_dir / "metadata.json").read_text())
    written = []
    for name, text in lagrangebench_configs(out_dir, meta).items():
        atomic_write_text(out_dir / name, text, mode=SHARED)
        written.append(out_dir / name)
    return written


def lagrangebench_configs(out_dir: Path, meta: dict) -> dict[str, str]:
    """lagrangebench.yaml (train and validate on the export) and lagrangebench_quick.yaml (QUICK_STEPS steps)."""
    folder = out_dir.resolve()
    valid = meta["num_trajs_valid"] or meta["num_trajs_test"]
    settings = {
        "extends": "defaults.yaml", "mode": "train", "model": "gns", "data_dir": str(folder),
        "eval_n_trajs": valid,  # its trainer asserts eval_n_trajs <= the validation trajectories (default 5)
        "test": not meta["num_trajs_valid"],  # validate on the test split where there is no valid one
        "neighbor_list_backend": "jaxmd_vmap", "f64": True,  # its defaults; matscipy needs f64: False (0.0.1)
        "metrics": ["mse", "e_kin"],
    }
    header = "\n".join([
        f"# LagrangeBench 0.0.1 on this lfcc export ({meta['case']}): from its repository's root,",
        f"#   python main.py -c {folder}/{{name}}",
        f"# case, radius and bounds come from metadata.json: default_connectivity_radius "
        f"{meta['default_connectivity_radius']}, bounds {meta['bounds']},",
        f"# {meta['num_particles_max']} particles a trajectory ({meta['lfcc_walls_kept']} of "
        f"{meta['lfcc_walls_total']} wall particles kept, dataset.export_walls={meta['lfcc_walls']})",
        "# known to fail in 0.0.1: neighbor_list_backend: matscipy with f64: True (an int32/int64 mismatch)", ""])
    # its trainer validates at step % eval_steps == 0 for steps 1 .. step_max - 1: half-way, once; a GNS of
    # a quarter the width and 2 of its 10 message passing steps, so that a CPU gets there in minutes
    quick = settings | {"step_max": QUICK_STEPS, "log_steps": QUICK_STEPS // 10, "eval_steps": QUICK_STEPS // 2,
                        "latent_dim": 32, "num_mp_steps": 2}
    return {name: header.format(name=name) + OmegaConf.to_yaml(OmegaConf.create(values))
            for name, values in (("lagrangebench.yaml", settings), ("lagrangebench_quick.yaml", quick))}


def _write_trajectory(grp, store: Store, s: Summary, offset: np.ndarray, pads: np.ndarray) -> np.ndarray:
    """One scene as a trajectory group; returns its displacement moments, of the positions as written."""
    g = store.open_scene(s.scene_id)

    def read(name: str) -> np.ndarray:
        return store.read_array(g, s.scene_id, name)

    fluid, box = read("positions"), read("boundary_points")[s.walls]
    frames, padding = len(fluid), len(pads)
    shifted = np.concatenate([fluid + offset, np.broadcast_to(box + offset, (frames,) + box.shape),
                              np.broadcast_to(pads, (frames,) + pads.shape)], axis=1).astype(np.float32)
    grp.create_dataset("position", data=shifted, compression="gzip")
    grp.create_dataset("particle_type", data=np.r_[np.full(fluid.shape[1], FLUID), np.full(len(box), WALL),
                                                   np.full(padding, PAD)].astype(np.int64))
    grp.create_dataset("lfcc_position", data=fluid, compression="gzip")
    grp.create_dataset("lfcc_velocity", data=read("velocities"), compression="gzip")
    grp.create_dataset("lfcc_density", data=read("density"), compression="gzip")
    grp.create_dataset("lfcc_boundary_points", data=box)
    grp.create_dataset("lfcc_boundary_normals", data=read("boundary_normals")[s.walls])
    grp.attrs["lfcc_scene_id"] = s.scene_id
    grp.attrs["lfcc_walls_total"] = s.walls_total
    # import redoes the checksums, and the walls' total from the attribute above
    grp.attrs["lfcc_attrs"] = json.dumps({k: v for k, v in g.attrs.items() if k not in ("checksums", WALLS_TOTAL)})
    return displacement_moments(shifted[:, :fluid.shape[1]])


def _memory_bytes() -> int:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def open_h5(path: Path) -> h5py.File:
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise UserInputError(f"{path}: not a readable HDF5 file ({err}); give LagrangeBench-style "
                             f"{{train,valid,test}}.h5 (as `lfcc data export` writes)") from None


def read_dataset(grp, name: str, where: str) -> np.ndarray:
    """One dataset of a trajectory, checked: present, fits in memory, readable, finite."""
    ds = grp.get(name)
    if not isinstance(ds, h5py.Dataset):
        raise UserInputError(f"{where}: no dataset {name!r}")
    size = ds.size * ds.dtype.itemsize
    if size > _memory_bytes() // 2:
        raise UserInputError(f"{where}: dataset {name!r} claims shape {ds.shape} ({size / 2**30:.1f} GiB), more "
                             f"than half this machine's memory")
    try:
        data = ds[...]
    except (OSError, ValueError, TypeError, MemoryError) as err:
        raise UserInputError(f"{where}: dataset {name!r} cannot be read ({type(err).__name__}: {err})") from None
    if data.dtype.kind not in "biuf":
        raise UserInputError(f"{where}: dataset {name!r} holds {data.dtype}, not numbers")
    if not np.isfinite(data).all():
        raise UserInputError(f"{where}: dataset {name!r} has non-finite values (NaN or inf)")
    return data


def check_trajectory(arrays: dict[str, np.ndarray], where: str) -> None:
    """The shapes a store scene needs: [T, N, 3] fluid trajectories, [T, N] density, [M, 3] walls."""
    pos = arrays["positions"]
    frames, particles = pos.shape[:2]
    expected = {"positions": (frames, particles, 3), "velocities": (frames, particles, 3),
                "density": (frames, particles), "boundary_points": (len(arrays["boundary_points"]), 3),
                "boundary_normals": arrays["boundary_points"].shape}
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise UserInputError(f"{where}: {name} has shape {arrays[name].shape}, expected {shape}")
    if particles < 1:
        raise UserInputError(f"{where}: no fluid particles (particle_type {FLUID}): nothing to import")


def read_metadata(in_dir: Path) -> dict:
    """metadata.json of a LagrangeBench data set, refused where lfcc cannot represent it."""
    path = in_dir / "metadata.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise InterchangeError(f"{path}: cannot read the data set's metadata ({err}); "
                               "a LagrangeBench data set has one beside its .h5 files") from None
    if not isinstance(meta, dict):
        raise InterchangeError(f"{path}: not a JSON object of metadata")
    missing = [k for k in ("dim", "dt", "dx") if k not in meta]
    if missing:
        raise InterchangeError(f"{path} lacks {', '.join(missing)}: lfcc needs them for the frame rate "
                               "(dt * write_every) and the particle radius (dx / 2)")
    dt, write_every = meta["dt"], meta.get("write_every", 1)
    if not (finite_number(dt) and dt > 0):
        raise InterchangeError(f"{path}: dt={dt!r} must be the solver's time step in seconds, a finite number > 0")
    if isinstance(write_every, bool) or not isinstance(write_every, int) or write_every < 1:
        raise InterchangeError(f"{path}: write_every={write_every!r} must be a whole number of steps >= 1")
    if not finite_number(meta["dx"]) or meta["dx"] <= 0:
        raise InterchangeError(f"{path}: dx={meta['dx']!r} must be the particle spacing in metres, a finite "
                               "number > 0 (lfcc's particle radius is dx / 2)")
    if "g_ext_magnitude" in meta and not finite_number(meta["g_ext_magnitude"]):
        raise InterchangeError(f"{path}: g_ext_magnitude={meta['g_ext_magnitude']!r} must be a finite number "
                               "(m/s^2 along -y)")
    for key in ("lfcc_offset", "lfcc_gravity"):
        value = meta.get(key, [0.0, 0.0, 0.0])
        if not (isinstance(value, list) and len(value) == 3 and all(map(finite_number, value))):
            raise InterchangeError(f"{path}: {key}={value!r} must be [x, y, z] of finite numbers (as `lfcc data "
                                   f"export` writes it), or absent")
    if isinstance(meta["dim"], bool) or not isinstance(meta["dim"], int):
        raise InterchangeError(f"{path}: dim={meta['dim']!r} is a {type(meta['dim']).__name__}; it must be the "
                               "whole number of spatial dimensions, written without quotes (\"dim\": 3)")
    if meta["dim"] != 3:
        raise InterchangeError(f"{path}: a {meta['dim']}D data set; lfcc's network is 3D, import a 3D one")
    for key in ("lfcc_walls_kept", "lfcc_walls_total"):
        if key in meta and (isinstance(meta[key], bool) or not isinstance(meta[key], int) or meta[key] < 0):
            raise InterchangeError(f"{path}: {key}={meta[key]!r} must be a count of wall particles (as `lfcc data "
                                   "export` writes it), or absent")
    if any(meta.get("periodic_boundary_conditions", [])):
        raise InterchangeError(f"{path}: periodic boundaries {meta['periodic_boundary_conditions']} are not "
                               "supported (lfcc's scenes are closed by wall particles): import a non-periodic "
                               "data set")
    return meta


def frame_rate(meta: dict) -> float:
    """Frames per second of a LagrangeBench data set: one frame every dt * write_every seconds."""
    fps = 1.0 / (float(meta["dt"]) * int(meta.get("write_every", 1)))
    return float(round(fps)) if abs(fps - round(fps)) < 1e-6 * fps else fps


def data_set_gravity(meta: dict) -> tuple[float, ...]:
    """lfcc's own vector, else LagrangeBench's g_ext_magnitude along -y (its convention)."""
    if "lfcc_gravity" in meta:
        return tuple(float(g) for g in meta["lfcc_gravity"])
    if "g_ext_magnitude" in meta:
        return (0.0, -float(meta["g_ext_magnitude"]), 0.0)
    raise InterchangeError("metadata.json gives no gravity (g_ext_magnitude): the learned step needs it; "
                           "add \"g_ext_magnitude\" (m/s^2 along -y) to the data set's metadata.json")


def step_mismatch(fps: float, gravity: tuple[float, ...]) -> list[str]:
    """How a data set differs from the frame rate and gravity the paper's network was designed for."""
    found = []
    if not math.isclose(fps, DatasetConfig.fps, rel_tol=1e-6):
        found.append(f"frame rate {fps:g} Hz, not {DatasetConfig.fps:g} Hz")
    if not np.allclose(gravity, GRAVITY, atol=1e-6):
        found.append(f"gravity {list(gravity)}, not {list(GRAVITY)}")
    return found


def _check_types(where: str, types: np.ndarray) -> None:
    moving = int((types == MOVING_WALL).sum())
    if moving:
        raise InterchangeError(f"{where}: {moving} moving-wall particles (type 2, e.g. a driven lid); "
                               "lfcc's boundary is static, so this data set cannot be imported")
    unknown = sorted(set(np.unique(types).tolist()) - {PAD, FLUID, WALL})
    if unknown:
        raise InterchangeError(f"{where}: particle types {unknown} (e.g. rigid bodies); lfcc imports "
                               "fluid (0), static walls (1) and padding (-1) only")
    for kind, what in ((FLUID, "fluid"), (WALL, "wall")):
        if not (types == kind).any():
            raise InterchangeError(f"{where}: no {what} particles (type {kind}); lfcc's scenes are fluid "
                                   "in a container of static wall particles")


def imported_spec(scene_id: str, split: str, meta: dict, fps: float, frames: int) -> dict:
    """The minimal scene spec that train and eval read: radius dx / 2, container "imported", no known effects."""
    return {"scene_id": scene_id, "split": split, "seed": None, "container": containers.IMPORTED, "bodies": [],
            "particle_radius": float(meta["dx"]) / 2, "density": None, "duration": (frames - 1) / fps, "fps": fps,
            "effects": {}, "format": scene_spec.FORMAT, "version": scene_spec.VERSION}


FOREIGN_MISSING = ["density", "boundary_normals"]  # what LagrangeBench's format does not hold


def _foreign_arrays(grp, meta: dict, fps: float, where: str) -> dict:
    """A trajectory lfcc did not write: positions with any lfcc offset undone, backward-difference
    velocities (frame 0 repeats frame 1), zero density and wall normals."""
    types = read_dataset(grp, "particle_type", where)
    position = read_dataset(grp, "position", where).astype(np.float64)
    if position.ndim != 3 or position.shape[2] != 3 or len(position) < 2 or types.shape != position.shape[1:2]:
        raise InterchangeError(f"{where}: position has shape {position.shape} and particle_type {types.shape}; "
                               f"expected [T, N, 3] with T >= 2, and [N]")
    position -= np.asarray(meta.get("lfcc_offset", [0.0, 0.0, 0.0]))
    fluid = position[:, types == FLUID].astype(np.float32)
    vel = np.zeros_like(fluid)
    vel[1:] = (fluid[1:] - fluid[:-1]) * np.float32(fps)
    vel[0] = vel[1]
    box = position[0, types == WALL].astype(np.float32)
    return {"positions": fluid, "velocities": vel, "density": np.zeros(fluid.shape[:2], np.float32),
            "boundary_points": box, "boundary_normals": np.zeros_like(box)}


LFCC_ARRAYS = {"positions": "lfcc_position", "velocities": "lfcc_velocity", "density": "lfcc_density",
               "boundary_points": "lfcc_boundary_points", "boundary_normals": "lfcc_boundary_normals"}


def _lfcc_arrays(grp, where: str) -> dict:
    return {ours: read_dataset(grp, theirs, where) for ours, theirs in LFCC_ARRAYS.items()}


def _lfcc_attrs(grp, where: str) -> dict:
    try:
        attrs = json.loads(grp.attrs["lfcc_attrs"])
    except (TypeError, ValueError) as err:
        raise InterchangeError(f"{where}: attribute lfcc_attrs is not JSON ({err})") from None
    if not isinstance(attrs, dict):
        raise InterchangeError(f"{where}: attribute lfcc_attrs is not a JSON object")
    return attrs


@dataclass
class Source:
    """A LagrangeBench data set checked for import: its metadata, frame rate, gravity and files."""
    path: Path
    meta: dict
    fps: float
    gravity: tuple[float, ...]
    files: list[tuple[str, Path]]  # (split, .h5 file)
    mismatch: list[str]  # how it differs from the paper's step (step_mismatch)


def inspect(in_dir: Path) -> Source:
    """Check a data set before anything is written, every trajectory read and checked as import will store it:
    a refused one leaves the store as it was."""
    meta = read_metadata(in_dir)
    fps, gravity = frame_rate(meta), data_set_gravity(meta)
    files = [(split, in_dir / f"{split}.h5") for split in SPLITS if (in_dir / f"{split}.h5").exists()]
    if not files:
        raise InterchangeError(f"{in_dir} has none of {', '.join(s + '.h5' for s in SPLITS)}")
    source = Source(in_dir, meta, fps, gravity, files, step_mismatch(fps, gravity))
    for _ in trajectories(source):
        pass
    return source


@dataclass
class Trajectory:
    """One trajectory of a data set as a store scene: checked, ready for Store.write_scene."""
    scene_id: str
    split: str
    arrays: dict[str, np.ndarray]
    attrs: dict
    foreign: bool  # not written by lfcc: what LagrangeBench lacks is stored as zeros


def trajectories(src: Source) -> Iterator[Trajectory]:
    """Each trajectory of the data set in turn, read and checked (an error names the file and trajectory)."""
    for split, path in src.files:
        with open_h5(path) as f:
            for name in sorted(f):
                where = f"{path}, trajectory {name}"
                grp = f[name]
                if not isinstance(grp, h5py.Group):
                    raise InterchangeError(f"{path}, {name}: not a trajectory group (one group per trajectory)")
                _check_types(where, read_dataset(grp, "particle_type", where))
                yield _trajectory(src, split, path, name, grp, where)


def _trajectory(src: Source, split: str, path: Path, name: str, grp, where: str) -> Trajectory:
    scene_id = safe_name(f"{where}: scene id (attribute lfcc_scene_id or the group name)",
                         str(grp.attrs.get("lfcc_scene_id", f"{src.path.name}-{split}-{name}")), StoreError)
    foreign = not ("lfcc_position" in grp and "lfcc_attrs" in grp.attrs)
    if foreign:
        arrays = _foreign_arrays(grp, src.meta, src.fps, where)
        attrs = {"spec": imported_spec(scene_id, split, src.meta, src.fps, len(arrays["positions"])),
                 "fps": src.fps, "gravity": list(src.gravity), "effects": None, "missing": FOREIGN_MISSING,
                 "step_mismatch": src.mismatch, "source": {"path": str(path.resolve()), "group": name}}
    else:  # written by lfcc: restore it exactly
        arrays, attrs = _lfcc_arrays(grp, where), _lfcc_attrs(grp, where)
        total = int(grp.attrs.get("lfcc_walls_total", 0))
        if total > len(arrays["boundary_points"]):  # a trimmed export: the store remembers the container's count
            attrs[WALLS_TOTAL] = total
    check_trajectory(arrays, where)
    return Trajectory(scene_id, split, {k: arrays[k] for k in TRAJECTORIES + STATIC}, attrs, foreign)


def trimmed_walls(meta: dict) -> str | None:
    """How an lfcc export thinned its walls (dataset.export_walls=reachable), or None if it kept them all."""
    kept, total = meta.get("lfcc_walls_kept"), meta.get("lfcc_walls_total")
    if kept is not None and total is not None:
        return f"{kept:,} of {total:,} wall particles" if kept < total else None
    return "only the wall particles near the fluid" if meta.get("lfcc_walls") == "reachable" else None


def import_h5(src: Source, store: Store, frames_per_chunk: int) -> list[str]:
    """Every trajectory of an inspected data set into the store; returns their scene ids."""
    trimmed = trimmed_walls(src.meta)
    if trimmed:
        print(f"lfcc data import: warning: {src.path} was exported with dataset.export_walls=reachable and holds "
              f"{trimmed}: its scenes' containers are open beyond that band (eval's leak measure and rollouts see "
              "holes); import an export made with dataset.export_walls=all for the whole container", file=sys.stderr)
    if src.mismatch:
        print(f"lfcc data import: warning: {src.path}: {'; '.join(src.mismatch)}. train and eval step with the data "
              "set's own values (recorded as `step_mismatch`); pretrained weights expect the paper's", file=sys.stderr)
    written, foreign = [], 0
    for t in trajectories(src):
        store.write_scene(t.scene_id, t.split, t.arrays, t.attrs, frames_per_chunk)
        written.append(t.scene_id)
        foreign += t.foreign
    if foreign:
        print(f"lfcc data import: {foreign} trajectories hold no {' or '.join(FOREIGN_MISSING)} (not in "
              "LagrangeBench's format): stored as zeros, listed in each scene's `missing` attribute", file=sys.stderr)
    return written
