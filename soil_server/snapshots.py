"""Surface velocity snapshots for ParaView (VTU files through meshio, optional).

Every ``snapshots.every`` macro steps the ground-surface velocity field is
written as ``<directory>/surface_<step>.vtu`` (quad cells, point data
``velocity``), plus a ``surface.pvd`` collection naming each file's time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .mesh import BoxMesh

__all__ = ["SurfaceSnapshots"]


class SurfaceSnapshots:
    def __init__(self, mesh: BoxMesh, directory: str, every: int):
        try:
            import meshio
        except ImportError as exc:
            raise InvalidArgument(
                "model.snapshots.every", "snapshots need the meshio package (pip install meshio)"
            ) from exc
        self._meshio = meshio
        self.mesh = mesh
        self.every = every
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        nx, ny = mesh.nx, mesh.ny
        X, Y = np.meshgrid(mesh.axis(0), mesh.axis(1))
        self.points = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        j, i = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
        n0 = (j * nx + i).ravel()
        self.cells = np.column_stack([n0, n0 + 1, n0 + nx + 1, n0 + nx])
        self.written: list[tuple[float, str]] = []

    def maybe_write(self, step: int, t: float, velocity: np.ndarray) -> None:
        """Write the surface of ``velocity`` (3, nz, ny, nx) when ``step`` is a multiple."""
        if self.every <= 0 or step % self.every != 0:
            return
        surf = velocity[:, -1].reshape(3, -1).T.copy()
        name = f"surface_{step:06d}.vtu"
        self._meshio.write(
            self.dir / name,
            self._meshio.Mesh(self.points, [("quad", self.cells)], point_data={"velocity": surf}),
        )
        self.written.append((t, name))
        entries = "\n".join(
            f'    <DataSet timestep="{tt:.9g}" file="{f}"/>' for tt, f in self.written
        )
        (self.dir / "surface.pvd").write_text(
            '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
            f"{entries}\n  </Collection>\n</VTKFile>\n"
        )
