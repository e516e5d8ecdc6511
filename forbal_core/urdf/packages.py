"""ROS package lookup without ROS: ``$(find pkg)`` and ``package://pkg/...`` resolved on disk.

A lab's description package (the authors' ``forbal_description``) is a folder with a
``package.xml`` naming it. ROS finds it through the ament index or ``ROS_PACKAGE_PATH``; here the
search order is: folders given explicitly (``--package-path``), then ``ROS_PACKAGE_PATH`` and each
``AMENT_PREFIX_PATH`` entry's ``share/``, then the URDF file's own ancestors and their children
(a colcon workspace's ``src/<repo>/<pkg>`` layout), so a checkout of the authors' repository works
as it is.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from urllib.parse import unquote, urlparse

from forbal_core.errors import UrdfError

_NAME = re.compile(r"<name>\s*([^<\s]+)\s*</name>")
#: How far up from the URDF file the search climbs (urdf/ -> pkg/ -> repo/ -> src/).
_ANCESTOR_LEVELS = 4


def package_name(folder: Path) -> str | None:
    """The ``<name>`` in ``folder/package.xml``, or None when there is none."""
    manifest = folder / "package.xml"
    if not manifest.is_file():
        return None
    m = _NAME.search(manifest.read_text("utf-8", errors="replace"))
    return m.group(1) if m else None


class PackageResolver:
    """Finds ROS packages by name in a list of folders.

    Args:
        search_paths: Folders that are a package or contain packages (one level down).
        near: A file whose ancestors (and their children) are searched after ``search_paths``.
        use_environment: Also search ``ROS_PACKAGE_PATH`` and ``AMENT_PREFIX_PATH``.
    """

    def __init__(
        self,
        search_paths: Iterable[str | Path] = (),
        *,
        near: str | Path | None = None,
        use_environment: bool = True,
    ) -> None:
        roots = [Path(p) for p in search_paths]
        if use_environment:
            roots += [
                Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p
            ]
            roots += [
                Path(p) / "share"
                for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
                if p
            ]
        if near is not None:
            here = Path(near).resolve().parent
            roots += [here, *list(here.parents)[: _ANCESTOR_LEVELS - 1]]
        self.roots: tuple[Path, ...] = tuple(dict.fromkeys(roots))
        self._cache: dict[str, Path] = {}

    def _candidates(self) -> Iterator[Path]:
        for root in self.roots:
            if not root.is_dir():
                continue
            yield root
            try:
                children = sorted(c for c in root.iterdir() if c.is_dir())
            except OSError:
                continue
            yield from children

    def find(self, name: str) -> Path:
        """The folder of package ``name``.

        Raises:
            UrdfError: No such package in the search folders (the message lists them).
        """
        if name in self._cache:
            return self._cache[name]
        for folder in self._candidates():
            if package_name(folder) == name:
                self._cache[name] = folder.resolve()
                return self._cache[name]
        raise UrdfError(
            f"ROS package {name!r} not found: no package.xml naming it in "
            f"{[str(r) for r in self.roots]} (add its folder with --package-path)",
            value=name,
            where=f"$(find {name})",
        )

    def resolve_uri(self, uri: str, *, base_dir: Path) -> Path:
        """A mesh or include reference as a path: ``package://pkg/rel``, ``file:///abs`` or a
        path relative to ``base_dir``.

        Raises:
            UrdfError: A ``package://`` URI whose package is not found.
        """
        if uri.startswith("package://"):
            rest = uri.removeprefix("package://")
            pkg, _, rel = rest.partition("/")
            return self.find(pkg) / rel
        if uri.startswith("file://"):
            return Path(unquote(urlparse(uri).path))
        p = Path(uri)
        return p if p.is_absolute() else (base_dir / p)
