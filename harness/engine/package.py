"""Opening packages received from others: ``.ssp`` systems and ``.fmu`` files, checked first.

An ``.ssp`` or ``.fmu`` is a zip archive that users receive from others, so opening one is a
security boundary. Every engine of the project (the master on fmpy, libcosim) and
:class:`harness.engine.fmu_instance.FMUInstance` open packages through this module, which refuses a
package before anything of it is written to disk if one member

* has an absolute name, or a ``..`` that leaves the package, or a backslash, a NUL or another
  control character in its name, or appears twice;
* is a symbolic link, a device, a FIFO or a socket, or is encrypted;
* is larger than :data:`LIMITS` ``member_bytes``, makes the package larger than ``total_bytes``
  unpacked, or compresses more than ``ratio`` times (a zip bomb);

and then extracts it into a private folder (mode 0700), writing each file as it is read and
stopping at the size its header declares. Every XML file (``SystemStructure.ssd``, parameter
files, each FMU's ``modelDescription.xml``) is parsed with DTDs and entities refused
(``defusedxml``: no entity expansion, no external entity). An ``.ssp``'s components must name
FMUs inside the package (no absolute path, no ``..`` out of it, no URI scheme), each of which is
checked the same way, and every connection must join a component's declared variables.

A refused package raises :class:`PackageError`, whose message is one line naming the package and
the member or rule, e.g. ``FlexibleArmSystem_2x4.ssp: member '../../x' escapes the package``.
Knows nothing about arms.
"""
from __future__ import annotations

import os
import re
import stat
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from urllib.parse import unquote

from defusedxml import DTDForbidden, EntitiesForbidden, ExternalReferenceForbidden
from defusedxml import ElementTree as SafeET


class PackageError(ValueError):
    """A package refused, or one that cannot be read; the message is one line."""


@dataclass(frozen=True)
class Limits:
    """What a package may hold. Sizes in bytes; ``ratio`` = unpacked / packed size of a member."""

    member_bytes: int = 1 << 30      # 1 GiB per member
    total_bytes: int = 4 << 30       # 4 GiB unpacked in all
    members: int = 20000
    ratio: float = 200.0             # for members above ratio_from_bytes
    ratio_from_bytes: int = 1 << 20
    xml_bytes: int = 64 << 20        # 64 MiB per XML file


LIMITS = Limits()
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")
_XML_SUFFIXES = (".xml", ".ssd", ".ssv", ".ssm", ".ssb")


def _member_path(package: str, name: str) -> PurePosixPath:
    """The relative path of member ``name``, or :class:`PackageError` if it may not be extracted."""
    if _CONTROL.search(name):
        raise PackageError(f"{package}: member {name!r} has a control character in its name")
    if "\\" in name:
        raise PackageError(f"{package}: member {name!r} has a backslash in its name")
    if name.startswith("/") or re.match(r"^[A-Za-z]:", name):
        raise PackageError(f"{package}: member {name!r} is an absolute path")
    parts = [p for p in name.split("/") if p not in ("", ".")]
    if ".." in parts:
        raise PackageError(f"{package}: member {name!r} escapes the package")
    if not parts:
        raise PackageError(f"{package}: member {name!r} has no name")
    return PurePosixPath(*parts)


def check_members(path, limits: Limits = LIMITS, label: str | None = None) -> list:
    """The members (``zipfile.ZipInfo``) of the zip at ``path``, each checked (see the module);
    :class:`PackageError` on the first that is refused. Nothing is extracted."""
    label = label or Path(path).name
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
    except FileNotFoundError:
        raise PackageError(f"{label}: no such file") from None
    except IsADirectoryError:
        raise PackageError(f"{label}: is a folder, not a package") from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise PackageError(f"{label}: not a readable zip archive (truncated or damaged?): {exc}") from None
    if len(infos) > limits.members:
        raise PackageError(f"{label}: {len(infos)} members, more than the limit of {limits.members}")
    seen, total = set(), 0
    for info in infos:
        rel = str(_member_path(label, info.filename))
        if rel in seen:
            raise PackageError(f"{label}: member {info.filename!r} appears twice")
        seen.add(rel)
        mode = (info.external_attr >> 16) & 0o170000
        if stat.S_ISLNK(mode):
            raise PackageError(f"{label}: member {info.filename!r} is a symbolic link")
        if mode and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
            raise PackageError(f"{label}: member {info.filename!r} is not a regular file (a device, FIFO or socket)")
        if info.flag_bits & 0x1:
            raise PackageError(f"{label}: member {info.filename!r} is encrypted")
        if info.file_size > limits.member_bytes:
            raise PackageError(f"{label}: member {info.filename!r} is {info.file_size} bytes unpacked, more than "
                               f"the limit of {limits.member_bytes}")
        if info.file_size > limits.ratio_from_bytes and info.file_size > limits.ratio * max(info.compress_size, 1):
            raise PackageError(f"{label}: member {info.filename!r} unpacks {info.file_size / max(info.compress_size, 1):.0f} "
                               f"times larger than it is packed (more than {limits.ratio:g}): a zip bomb?")
        total += info.file_size
        if total > limits.total_bytes:
            raise PackageError(f"{label}: more than {limits.total_bytes} bytes unpacked in all")
    return infos


def private_folder(prefix: str = "flexarm_pkg_") -> Path:
    """A new folder only this user can read (mode 0700)."""
    return Path(tempfile.mkdtemp(prefix=prefix))


def extract(path, dest=None, include=None, limits: Limits = LIMITS, label: str | None = None) -> Path:
    """Check the zip at ``path`` (:func:`check_members`) and extract it into ``dest`` (a new
    private folder if None; created if missing). ``include(name)`` selects members. Returns the folder.

    Each file is created new (never through an existing file or link) and written as it is read;
    a member that unpacks larger than its header says, or whose CRC is wrong, stops the extraction
    with :class:`PackageError`."""
    label = label or Path(path).name
    infos = check_members(path, limits, label)
    dest = private_folder() if dest is None else Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    root = dest.resolve()
    with zipfile.ZipFile(path) as z:
        for info in infos:
            if include is not None and not include(info.filename):
                continue
            rel = _member_path(label, info.filename)
            target = root.joinpath(*rel.parts)
            if root not in target.parents:  # belt and braces: _member_path already refused it
                raise PackageError(f"{label}: member {info.filename!r} escapes the package")
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            for parent in target.parents:
                if parent == root:
                    break
                if parent.is_symlink():
                    raise PackageError(f"{label}: member {info.filename!r} is below a link")
            try:
                fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
            except FileExistsError:
                raise PackageError(f"{label}: member {info.filename!r} exists already in {dest}") from None
            written = 0
            try:
                with os.fdopen(fd, "wb") as out, z.open(info) as src:
                    while True:
                        chunk = src.read(1 << 20)
                        if not chunk:
                            break
                        written += len(chunk)
                        if written > info.file_size:
                            raise PackageError(f"{label}: member {info.filename!r} unpacks larger than its "
                                               f"header says ({info.file_size} bytes)")
                        out.write(chunk)
            except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
                if isinstance(exc, PackageError):
                    raise
                raise PackageError(f"{label}: member {info.filename!r} cannot be read: {exc}") from None
    return dest


def parse_xml(path, label: str, limits: Limits = LIMITS):
    """The root element of the XML file ``path``, parsed with DTDs and entities refused."""
    path = Path(path)
    if path.stat().st_size > limits.xml_bytes:
        raise PackageError(f"{label}: {path.stat().st_size} bytes of XML, more than the limit of {limits.xml_bytes}")
    try:
        return SafeET.parse(str(path), forbid_dtd=True, forbid_entities=True, forbid_external=True).getroot()
    except (DTDForbidden, EntitiesForbidden, ExternalReferenceForbidden):
        raise PackageError(f"{label}: declares a DTD or entities, which are refused") from None
    except SafeET.ParseError as exc:
        raise PackageError(f"{label}: not well-formed XML ({exc})") from None


def check_fmu(path, limits: Limits = LIMITS, label: str | None = None) -> list:
    """Check an ``.fmu`` without extracting it: its members, and its ``modelDescription.xml``
    (parsed safely). Returns its variables' names."""
    label = label or Path(path).name
    infos = check_members(path, limits, label)
    names = {i.filename for i in infos}
    if "modelDescription.xml" not in names:
        raise PackageError(f"{label}: has no modelDescription.xml at its root (not an FMU)")
    with zipfile.ZipFile(path) as z, tempfile.TemporaryDirectory() as tmp:
        info = z.getinfo("modelDescription.xml")
        if info.file_size > limits.xml_bytes:
            raise PackageError(f"{label}: modelDescription.xml is {info.file_size} bytes, more than the limit")
        md = Path(tmp) / "modelDescription.xml"
        md.write_bytes(z.read(info))
        root = parse_xml(md, f"{label}: modelDescription.xml", limits)
    variables = root.find("ModelVariables")
    if variables is None:
        return []
    names = []
    for sv in variables:
        names.append(sv.get("name"))
        # an FMI 3.0 array with fixed dimensions: its elements too, named as FMI 2.0 scalars (phi[1,2])
        dims = [d.get("start") for d in sv.findall("Dimension")]
        if dims and all(d is not None and d.isdigit() and 0 < int(d) <= limits.xml_bytes for d in dims):
            import numpy as np

            shape = tuple(int(d) for d in dims)
            if int(np.prod(shape)) <= limits.xml_bytes:
                names += [f"{sv.get('name')}[{','.join(str(k + 1) for k in idx)}]" for idx in np.ndindex(*shape)]
    return names


def resolve_source(package: str, component: str, source, folder: Path) -> Path:
    """The file of a component's ``source`` inside the extracted package ``folder``."""
    if not source:
        raise PackageError(f"{package}: component {component!r} has no source")
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:", source):
        raise PackageError(f"{package}: component {component!r}: source {source!r} is a URI, "
                           "not a file inside the package")
    rel = unquote(source)
    if "\\" in rel or rel.startswith("/") or ".." in [p for p in rel.split("/")]:
        raise PackageError(f"{package}: component {component!r}: source {source!r} is outside the package")
    target = (folder / rel).resolve()
    if folder.resolve() not in target.parents or not target.is_file():
        raise PackageError(f"{package}: component {component!r}: source {source!r} is not in the package")
    return target


def check_xml_members(folder: Path, package: str, limits: Limits = LIMITS) -> None:
    """Parse every XML file of an extracted package (entities refused); FMUs are checked apart."""
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.suffix.lower() in _XML_SUFFIXES:
            parse_xml(path, f"{package}: member '{path.relative_to(folder).as_posix()}'", limits)
