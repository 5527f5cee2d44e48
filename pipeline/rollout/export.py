"""Rollout exports, each through a kept library: npz (numpy), PLY (plyfile), VTK .vtu + .pvd (pyevtk).

- npz, `rollout.npz_layout=run`: one `rollout.npz` with positions and velocities
  [F, N, 3] indexed by particle id (NaN where a particle is not present: not yet
  emitted or removed), `present` [F, N], `time` [F]; `frame`: `npz/frame_<k>.npz` with
  pos, vel, ids of the particles present.
- PLY: `ply/frame_<k>.ply`, binary point clouds with x y z, vx vy vz (float32) and id
  (ParaView and Blender open them).
- VTK: `vtk/frame_<k>.vtu` (points with velocity, speed, id) and `rollout.pvd`, the time
  series ParaView plays.
Every file is written under a temporary name and renamed.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.paths import atomic_file, atomic_write_text
from pipeline.rollout.simulate import Frame

def _name(k: int) -> str:
    return f"frame_{k:05d}"


def write_ply(path: Path, f: Frame) -> None:
    from plyfile import PlyData, PlyElement

    fields = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("vx", "f4"), ("vy", "f4"), ("vz", "f4"), ("id", "i4")]
    rows = np.empty(len(f.ids), dtype=fields)
    for k, axis in enumerate("xyz"):
        rows[axis], rows[f"v{axis}"] = f.pos[:, k], f.vel[:, k]
    rows["id"] = f.ids
    with atomic_file(path) as tmp:
        PlyData([PlyElement.describe(rows, "vertex")]).write(str(tmp))


# pyevtk refuses a piece of no points (an assert), so a frame with none (an emitter not yet started, every
# particle removed) is this file: the same point fields, empty, which ParaView and meshio read as 0 points
EMPTY_VTU = """<?xml version="1.0"?>
<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian">
<UnstructuredGrid>
<Piece NumberOfPoints="0" NumberOfCells="0">
<PointData>
<DataArray type="Float32" Name="velocity" NumberOfComponents="3" format="ascii"> </DataArray>
<DataArray type="Float32" Name="speed" NumberOfComponents="1" format="ascii"> </DataArray>
<DataArray type="Int32" Name="id" NumberOfComponents="1" format="ascii"> </DataArray>
</PointData>
<Points><DataArray type="Float32" NumberOfComponents="3" format="ascii"> </DataArray></Points>
<Cells>
<DataArray type="Int32" Name="connectivity" format="ascii"> </DataArray>
<DataArray type="Int32" Name="offsets" format="ascii"> </DataArray>
<DataArray type="UInt8" Name="types" format="ascii"> </DataArray>
</Cells>
</Piece>
</UnstructuredGrid>
</VTKFile>
"""


def write_vtu(path: Path, f: Frame) -> None:
    from pyevtk.hl import pointsToVTK

    if len(f.ids) == 0:
        atomic_write_text(path, EMPTY_VTU)
        return
    p = [np.ascontiguousarray(f.pos[:, k], dtype=np.float32) for k in range(3)]
    v = tuple(np.ascontiguousarray(f.vel[:, k], dtype=np.float32) for k in range(3))
    data = {"velocity": v, "speed": np.linalg.norm(f.vel, axis=1).astype(np.float32),
            "id": np.ascontiguousarray(f.ids, dtype=np.int32)}
    with atomic_file(path) as tmp:
        pointsToVTK(str(tmp.with_suffix("")), *p, data=data)


def write_pvd(path: Path, files: list[tuple[Path, float]]) -> None:
    from pyevtk.vtk import VtkGroup

    with atomic_file(path) as tmp:
        group = VtkGroup(str(tmp.with_suffix("")))
        for file, t in files:
            group.addFile(filepath=str(file), sim_time=t)
        group.save()


class Exporter:
    def __init__(self, out: Path, formats: list[str], npz_layout: str = "run"):
        self.out, self.formats, self.npz_layout = out, list(formats), npz_layout
        self.frames: list[Frame] = []  # kept for the one-file npz only
        self.vtu: list[tuple[Path, float]] = []
        self.written: list[Path] = []

    def add(self, f: Frame) -> None:
        if "npz" in self.formats:
            if self.npz_layout == "run":
                self.frames.append(f)
            else:
                path = self.out / "npz" / f"{_name(f.index)}.npz"
                with atomic_file(path) as tmp:
                    np.savez(tmp, pos=f.pos, vel=f.vel, ids=f.ids, time=f.time)
                self.written.append(path)
        if "ply" in self.formats:
            path = self.out / "ply" / f"{_name(f.index)}.ply"
            write_ply(path, f)
            self.written.append(path)
        if "vtk" in self.formats:
            path = self.out / "vtk" / f"{_name(f.index)}.vtu"
            write_vtu(path, f)
            self.vtu.append((path, f.time))
            self.written.append(path)

    def close(self) -> list[Path]:
        """Writes the per-run files; returns those a user opens first (the npz, the .pvd)."""
        main = []
        if self.frames:
            main.append(self.out / "rollout.npz")
            n = max(int(f.ids.max()) + 1 if len(f.ids) else 0 for f in self.frames)
            pos = np.full((len(self.frames), n, 3), np.nan, np.float32)
            vel = np.full_like(pos, np.nan)
            present = np.zeros((len(self.frames), n), bool)
            for k, f in enumerate(self.frames):
                pos[k, f.ids], vel[k, f.ids], present[k, f.ids] = f.pos, f.vel, True
            with atomic_file(main[-1]) as tmp:
                np.savez_compressed(tmp, positions=pos, velocities=vel, present=present,
                                    time=np.array([f.time for f in self.frames]))
        if self.vtu:
            main.append(self.out / "rollout.pvd")
            write_pvd(main[-1], self.vtu)
        return main
