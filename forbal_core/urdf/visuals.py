"""Meshes of an imported URDF: each ``<visual><mesh>`` as a ``[visual]`` entry of the robot file.

Mesh files are found like ROS finds them (``package://pkg/...`` through the package search of
:mod:`forbal_core.urdf.packages`, paths relative to the URDF file); the robot file names their
common folder as ``mesh_dir``. A mesh that cannot be found is left out with a note: meshes only
change how the arm is drawn.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forbal_core.errors import UrdfError
from forbal_core.urdf.shape import FiveBarTree, link_xpath
from forbal_core.urdf.transforms import rpy_of

Array = NDArray[np.float64]


def read_meshes(
    tree: FiveBarTree, fixed: Mapping[str, tuple[Array, Array]]
) -> tuple[dict[str, Any] | None, list[str]]:
    """The ``visual`` section for ``tree`` (None when no mesh file was found) and notes.

    Args:
        tree: The five-bar.
        fixed: URDF link -> its constant pose ``(R, p)`` in its console frame.
    """
    by_link = {link: frame for frame, link in tree.frame_links.items()} | tree.attached
    found: list[tuple[str, Path, Array, Array, list[float]]] = []
    notes: list[str] = []
    for link, (R, p) in fixed.items():
        for v in tree.urdf.link_map[link].visuals:
            mesh = v.geometry.mesh if v.geometry is not None else None
            if mesh is None:
                continue
            try:
                path = tree.source.resolver.resolve_uri(
                    mesh.filename, base_dir=tree.source.path.parent
                )
            except UrdfError as exc:
                notes.append(f"{link_xpath(link)} mesh {mesh.filename}: {exc.message}; not drawn")
                continue
            if not path.is_file():
                notes.append(f"{link_xpath(link)} mesh {mesh.filename}: no file {path}; not drawn")
                continue
            origin = np.eye(4) if v.origin is None else np.asarray(v.origin, dtype=float)
            scale = mesh.scale
            if scale is None:
                scale_list = [1.0, 1.0, 1.0]
            else:
                scale_list = np.broadcast_to(np.asarray(scale, dtype=float), (3,)).tolist()
            found.append(
                (
                    by_link[link],
                    path.resolve(),
                    R @ origin[:3, :3],
                    p + R @ origin[:3, 3],
                    scale_list,
                )
            )
    if not found:
        return None, notes
    folder = Path(os.path.commonpath([str(f[1].parent) for f in found]))
    meshes = [
        {
            "frame": frame,
            "file": path.relative_to(folder).as_posix(),
            "xyz_m": xyz.tolist(),
            "rpy_rad": rpy_of(R).tolist(),
            "scale": scale,
        }
        for frame, path, R, xyz, scale in found
    ]
    return {"mesh_dir": str(folder), "meshes": meshes}, notes
