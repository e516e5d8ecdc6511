"""Reading a lab's robot description: a plain URDF, or a xacro expanded by the ``xacro`` package.

``$(find pkg)`` in a xacro is resolved by :class:`~forbal_core.urdf.packages.PackageResolver`
instead of the ament index (there is no ROS installation here), so the authors'
``forbal2.urdf.xacro`` / ``forbal5.urdf.xacro`` expand from a plain checkout of their repository.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from lxml import etree

from forbal_core.errors import UrdfError
from forbal_core.urdf.packages import PackageResolver

#: xacro keeps its include and macro stacks in module globals: one expansion at a time.
_XACRO_LOCK = threading.Lock()
_XACRO_NS = "http://www.ros.org/wiki/xacro"
_MAX_BYTES = 20 * 1024 * 1024


@dataclass(frozen=True)
class UrdfSource:
    """A URDF document ready to parse.

    Attributes:
        path: The file it came from.
        xml: The URDF XML (after xacro expansion), as bytes.
        root: The parsed ``<robot>`` element.
        resolver: Resolves ``package://`` references in it (meshes).
        expanded: True when it was a xacro.
    """

    path: Path
    xml: bytes
    root: etree._Element
    resolver: PackageResolver
    expanded: bool


def _is_xacro(path: Path, text: bytes) -> bool:
    return path.name.endswith(".xacro") or b"ros.org/wiki/xacro" in text[:4096]


@contextmanager
def _find_with(resolver: PackageResolver) -> Iterator[None]:
    """Route xacro's ``$(find pkg)`` (ament index only) through ``resolver`` while expanding."""
    from xacro import substitution_args as sa

    original_fn = sa._eval_find
    original_dict = sa._eval_dict.get("find")

    def find(pkg: str) -> str:
        return str(resolver.find(pkg))

    sa._eval_find = find
    sa._eval_dict["find"] = find
    try:
        yield
    finally:
        sa._eval_find = original_fn
        sa._eval_dict["find"] = original_dict


def _expand_xacro(path: Path, resolver: PackageResolver, args: Mapping[str, str]) -> bytes:
    import xacro

    with _XACRO_LOCK, _find_with(resolver):
        try:
            doc = xacro.process_file(str(path), mappings=dict(args), verbosity=0)
        except UrdfError as exc:
            raise UrdfError(f"{path}: {exc.message}", value=exc.value, where=exc.where) from exc
        except Exception as exc:  # xacro raises XacroException, ExpatError, OSError, ...
            # xacro wraps the root cause; name the file it was in when it failed.
            stack = [str(f) for f in (xacro.filestack or []) if f]
            inner: BaseException = exc
            while isinstance(getattr(inner, "exc", None), BaseException):
                inner = inner.exc  # type: ignore[attr-defined]
            if isinstance(inner, UrdfError):
                raise UrdfError(
                    f"{path}: {inner.message}", value=inner.value, where=inner.where
                ) from exc
            where = stack[-1] if stack else str(path)
            raise UrdfError(f"{path}: xacro failed in {where}: {exc}", where=where) from exc
    xml: bytes = doc.toxml(encoding="utf-8")
    return xml


def read_urdf(
    path: str | Path,
    *,
    package_paths: Sequence[str | Path] = (),
    xacro_args: Mapping[str, str] | None = None,
) -> UrdfSource:
    """Read ``path`` (URDF, or xacro expanded with ``xacro_args``) and parse it strictly.

    Args:
        path: A ``.urdf`` or ``.xacro`` / ``.urdf.xacro`` file.
        package_paths: Extra folders to find ROS packages in (see
            :class:`~forbal_core.urdf.packages.PackageResolver`).
        xacro_args: ``name: value`` for the xacro's ``<xacro:arg>`` (like ``name:=value``).

    Raises:
        UrdfError: Missing file, xacro failure, malformed XML, or a root that is not ``<robot>``.
    """
    p = Path(path)
    if not p.is_file():
        raise UrdfError(f"URDF file {str(p)!r} not found", value=str(p), where=str(p))
    if p.stat().st_size > _MAX_BYTES:
        raise UrdfError(
            f"{p}: {p.stat().st_size} bytes, larger than {_MAX_BYTES} (a URDF, not a mesh?)",
            value=p.stat().st_size,
            allowed=(0, _MAX_BYTES),
            where=str(p),
        )
    raw = p.read_bytes()
    resolver = PackageResolver(package_paths, near=p)
    expanded = _is_xacro(p, raw)
    xml = _expand_xacro(p, resolver, xacro_args or {}) if expanded else raw
    try:
        root = etree.fromstring(xml, parser=etree.XMLParser(remove_comments=True))
    except etree.XMLSyntaxError as exc:
        raise UrdfError(f"{p}: not well-formed XML: {exc}", where=f"{p}:{exc.lineno}") from exc
    if not isinstance(root.tag, str) or etree.QName(root).localname != "robot":
        raise UrdfError(
            f"{p}: the root element is <{root.tag}>, a URDF's is <robot>", where="robot"
        )
    return UrdfSource(path=p, xml=xml, root=root, resolver=resolver, expanded=expanded)
