"""Soil snapshots for ParaView: VTU files through meshio (the ``soil`` extra), optional.

Every ``snapshots.every`` macro steps the soil writes, into its snapshot directory,

* ``surface_<step>.vtu``: the ground surface z = 0 (quad cells), and with
  ``snapshots.volume`` also ``volume_<step>.vtu``: the whole box (hexahedra);
* point data ``displacement [m]`` and ``velocity [m/s]`` (3 components each, x along
  the track, y away from it, z up), the unit in the array's name since VTK has no
  unit field;
* ``surface.pvd`` (and ``volume.pvd``): the collection naming each file's time, so that
  ParaView opens the whole time series at once (File > Open ``surface.pvd``). The
  collection is rewritten after each snapshot by a rename, so it is complete and valid
  at every moment, also in a run that was interrupted.

Where the files go is the server's to decide, not a peer's: ``snapshots.directory`` is
relative to the server's snapshot root (``railcosim serve soil --snapshot-root``, the
server's working directory by default) and must stay inside it — an absolute path or one
with ``..`` is refused (INVALID_ARGUMENT naming ``model.snapshots.directory``), so a peer
cannot make the server write anywhere else on its disk.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .confined_path import snapshot_directory
from .mesh import BoxMesh

__all__ = ["FIELDS", "Snapshots", "snapshot_directory"]

#: Point-data arrays of every snapshot: name -> which field.
FIELDS = {"displacement [m]": "displacement", "velocity [m/s]": "velocity"}
#: meshio's (VTK's) hexahedron from the mesh's local order a + 2b + 4c.
_HEX = [0, 1, 3, 2, 4, 5, 7, 6]


class Snapshots:
    """Writes the snapshots of one session (module doc)."""

    def __init__(self, mesh: BoxMesh, directory: Path, every: int, volume: bool = False):
        try:
            import meshio
        except ImportError as exc:
            raise InvalidArgument(
                "model.snapshots.every",
                "snapshots need the meshio package (pip install 'railcosim[soil]')") from exc
        self._meshio = meshio
        self.mesh = mesh
        self.every = every
        self.volume = volume
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        nx, ny, _ = mesh.n
        X, Y = np.meshgrid(mesh.axis(0), mesh.axis(1))
        self.surface_points = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        j, i = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
        n0 = (j * nx + i).ravel()
        self.surface_cells = np.column_stack([n0, n0 + 1, n0 + nx + 1, n0 + nx])
        #: (time, file name) of each snapshot written, per collection ("surface", "volume").
        self.written: dict[str, list[tuple[float, str]]] = {"surface": [], "volume": []}

    def maybe_write(self, step: int, t: float, displacement: np.ndarray,
                    velocity: np.ndarray) -> None:
        """Write the snapshot of step ``step`` at time ``t`` when it is one (fields of
        shape (3, nz, ny, nx), in m and m/s)."""
        if self.every <= 0 or step % self.every != 0:
            return
        fields = {"displacement": displacement, "velocity": velocity}
        surface = {name: fields[f][:, -1].reshape(3, -1).T.copy() for name, f in FIELDS.items()}
        self._write("surface", step, t, self.surface_points, [("quad", self.surface_cells)],
                    surface)
        if self.volume:
            volume = {name: fields[f].reshape(3, -1).T.copy() for name, f in FIELDS.items()}
            cells = self.mesh.element_nodes()[:, _HEX]
            self._write("volume", step, t, self.mesh.coordinates(), [("hexahedron", cells)],
                        volume)

    def _write(self, kind: str, step: int, t: float, points: np.ndarray, cells: list,
               data: dict[str, np.ndarray]) -> None:
        name = f"{kind}_{step:06d}.vtu"
        self._meshio.write(self.dir / name,
                           self._meshio.Mesh(points, cells, point_data=data))
        self.written[kind].append((t, name))
        entries = "\n".join(
            f'    <DataSet timestep="{tt:.9g}" file="{f}"/>' for tt, f in self.written[kind])
        pvd = self.dir / f"{kind}.pvd"
        tmp = pvd.with_name(f".{pvd.name}.tmp")
        tmp.write_text(
            '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
            f"{entries}\n  </Collection>\n</VTKFile>\n")
        os.replace(tmp, pvd)
