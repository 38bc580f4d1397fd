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

import errno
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
    depth: int = 64                  # folders in a member's name
    name_chars: int = 1024           # characters in a member's name
    array_elements: int = 1 << 18    # elements of all FMI 3.0 arrays of one FMU together (262,144)


LIMITS = Limits()
#: errno values of a write that failed for want of space (a full disk, a quota, a file size
#: limit) or of a device error: reported as a failed write, never as a refused package.
WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO)
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")
_XML_SUFFIXES = (".xml", ".ssd", ".ssv", ".ssm", ".ssb")


def _member_path(package: str, name: str, limits: Limits = LIMITS) -> PurePosixPath:
    """The relative path of member ``name``, or :class:`PackageError` if it may not be extracted."""
    if name.count("/") > limits.depth:
        raise PackageError(f"{package}: member {name[:60]!r}... is {name.count('/')} folders deep, more than the "
                           f"limit of {limits.depth}")
    if len(name) > limits.name_chars:
        raise PackageError(f"{package}: member {name[:60]!r}... has a name of {len(name)} characters, more than "
                           f"the limit of {limits.name_chars}")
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
        rel = str(_member_path(label, info.filename, limits))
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
            rel = _member_path(label, info.filename, limits)
            target = root.joinpath(*rel.parts)
            if root not in target.parents:  # belt and braces: _member_path already refused it
                raise PackageError(f"{label}: member {info.filename!r} escapes the package")
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            try:
                target.parent.mkdir(parents=True, exist_ok=True)
                for parent in target.parents:
                    if parent == root:
                        break
                    if parent.is_symlink():
                        raise PackageError(f"{label}: member {info.filename!r} is below a link")
                fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
            except FileExistsError:
                raise PackageError(f"{label}: member {info.filename!r} exists already in {dest}") from None
            except OSError as exc:
                if exc.errno in WRITE_ERRNOS:  # the disk, not the package: reported as such
                    raise
                raise PackageError(f"{label}: member {info.filename!r} cannot be extracted here "
                                   f"({exc.strerror or exc})") from None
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
                if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
                    raise OSError(exc.errno, exc.strerror, str(target)) from None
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


#: A model identifier is a C identifier (FMI 2.0 and 3.0): it names the binary and its functions.
C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,199}\Z")
#: Value references are fmi2ValueReference / fmi3ValueReference: unsigned 32-bit integers.
VR_MAX = (1 << 32) - 1
#: The range of each integer type of FMI 2.0 and 3.0 (Enumeration is fmi2Integer / fmi3Int64).
INT_RANGES = {"Integer": (-(1 << 31), (1 << 31) - 1), "Int8": (-(1 << 7), (1 << 7) - 1),
              "UInt8": (0, (1 << 8) - 1), "Int16": (-(1 << 15), (1 << 15) - 1), "UInt16": (0, (1 << 16) - 1),
              "Int32": (-(1 << 31), (1 << 31) - 1), "UInt32": (0, (1 << 32) - 1),
              "Int64": (-(1 << 63), (1 << 63) - 1), "UInt64": (0, (1 << 64) - 1)}
REAL_TYPES = ("Real", "Float64", "Float32")
_FMI3_TYPES = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
               "Boolean", "String", "Binary", "Enumeration", "Clock")


@dataclass(frozen=True)
class Variable:
    """What a model description declares of one variable (an FMI 3.0 array element gets its array's).

    ``type`` is the FMI type name (``Real``, ``Integer``, ``Float64``, ``Int32``, ...); ``minimum``
    and ``maximum`` are the declared bounds (None when not declared)."""

    name: str
    type: str
    causality: str
    variability: str
    minimum: float | None = None
    maximum: float | None = None


@dataclass(frozen=True)
class FMUDescription:
    """A checked FMU: its FMI version (2 or 3), model identifier and variables by name (FMI 3.0
    array elements also by their FMI 2.0-style names, ``phi[1,2]``)."""

    fmi_version: int
    model_identifier: str
    variables: dict


def _elf_header(data: bytes):
    """``(class, machine)`` of an ELF header (class 1: 32-bit, 2: 64-bit), or None if it is not one."""
    if len(data) < 20 or data[:4] != b"\x7fELF" or data[5] not in (1, 2):
        return None
    return data[4], int.from_bytes(data[18:20], "little" if data[5] == 1 else "big")


def _host_elf():
    try:
        with open("/proc/self/exe", "rb") as fh:
            return _elf_header(fh.read(64))
    except OSError:
        return None


def _check_binary(label: str, z: zipfile.ZipFile, names: set, fmi_version: int, ident: str) -> None:
    """The binary a host would load for this platform exists and is a library this host can load."""
    import fmpy

    folder = fmpy.platform_tuple if fmi_version == 3 else fmpy.platform
    member = f"binaries/{folder}/{ident}{fmpy.sharedLibraryExtension}"
    if member not in names:
        raise PackageError(f"{label}: member {member!r}: missing (the FMU has no binary for this platform)")
    host = _host_elf()
    if host is None:  # not an ELF host (macOS, Windows): the loader's own error will do
        return
    with z.open(member) as fh:
        found = _elf_header(fh.read(64))
    if found is None:
        raise PackageError(f"{label}: member {member!r}: not a shared library (no ELF header)")
    if found[0] != host[0]:
        raise PackageError(f"{label}: member {member!r}: a {32 if found[0] == 1 else 64}-bit library; this host "
                           f"is {32 if host[0] == 1 else 64}-bit")
    if found[1] != host[1]:
        raise PackageError(f"{label}: member {member!r}: built for another processor (ELF machine {found[1]}, "
                           f"this host {host[1]})")


def _number(text):
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value


def describe_model(root, label: str, limits: Limits = LIMITS) -> FMUDescription:
    """Check a parsed ``modelDescription.xml`` (``root``) of an FMU a host will run:
    FMI 2.0 or 3.0, a co-simulation interface, a model identifier that is a C identifier, value
    references that are unsigned 32-bit integers, FMI 3.0 array sizes computed exactly and at most
    ``limits.array_elements`` elements in all. :class:`PackageError` (one line) otherwise."""
    md = f"{label}: member 'modelDescription.xml'"
    version = str(root.get("fmiVersion") or "")
    if version.startswith("2."):
        fmi_version = 2
    elif version.startswith("3."):
        fmi_version = 3
    else:
        raise PackageError(f"{md}: fmiVersion {version!r}: FMI 2.0 and 3.0 co-simulation FMUs are supported")
    cs = root.find("CoSimulation")
    if cs is None:
        what = "model exchange only" if root.find("ModelExchange") is not None else "no CoSimulation element"
        raise PackageError(f"{md}: not a co-simulation FMU ({what})")
    ident = cs.get("modelIdentifier") or ""
    if not C_IDENTIFIER.match(ident):
        raise PackageError(f"{md}: modelIdentifier {ident[:80]!r} is not a C identifier (it names the binary)")
    elements = root.find("ModelVariables")
    declared = [] if elements is None else list(elements)
    if fmi_version == 2:
        declared = [sv for sv in declared if sv.tag == "ScalarVariable"]
    else:
        declared = [sv for sv in declared if sv.tag in _FMI3_TYPES]
    starts = {}
    for sv in declared:
        name = sv.get("name") or ""
        vr = sv.get("valueReference")
        if vr is None or not vr.isdigit() or int(vr) > VR_MAX:
            raise PackageError(f"{md}: variable {name[:80]!r}: valueReference {vr!r} is not an unsigned "
                               "32-bit integer")
        starts[int(vr)] = sv.get("start")
    variables, n_elements = {}, 0
    for sv in declared:
        name = sv.get("name") or ""
        if fmi_version == 2:
            kind = next((c for c in sv if c.tag in ("Real", "Integer", "Boolean", "String", "Enumeration")), None)
            if kind is None:
                raise PackageError(f"{md}: variable {name[:80]!r} has no type element")
            vtype, bounds = kind.tag, kind
        else:
            vtype, bounds = sv.tag, sv
        info = Variable(name, vtype, sv.get("causality", "local"), sv.get("variability", "continuous"),
                        _number(bounds.get("min")), _number(bounds.get("max")))
        variables[name] = info
        dims = sv.findall("Dimension") if fmi_version == 3 else []
        if not dims:
            continue
        shape = []
        for d in dims:
            text = d.get("start")
            if text is None and (d.get("valueReference") or "").isdigit():
                text = starts.get(int(d.get("valueReference")))  # a structural parameter's start
            if text is None or not text.strip().isdigit() or int(text) < 1:
                raise PackageError(f"{md}: variable {name[:80]!r}: Dimension {text!r} is not a size >= 1")
            shape.append(int(text))
        size = 1
        for n in shape:  # Python integers: no overflow, however large the sizes
            size *= n
            if size > limits.array_elements:
                break
        n_elements += size
        if n_elements > limits.array_elements:
            raise PackageError(f"{md}: variable {name[:80]!r}: arrays of "
                               f"{' x '.join(str(n) for n in shape)} elements, more than the limit of "
                               f"{limits.array_elements} array elements per FMU")
        import numpy as np

        for idx in np.ndindex(*shape):
            el = f"{name}[{','.join(str(k + 1) for k in idx)}]"
            variables[el] = Variable(el, *(getattr(info, f) for f in ("type", "causality", "variability",
                                                                      "minimum", "maximum")))
    return FMUDescription(fmi_version, ident, variables)


def describe_fmu(path, limits: Limits = LIMITS, label: str | None = None, binary: bool = True) -> FMUDescription:
    """Check an ``.fmu`` without extracting it: its members (:func:`check_members`), its
    ``modelDescription.xml`` (parsed safely, :func:`describe_model`) and, if ``binary``, that the
    library a host would load for this platform is there and fits this host (an ELF library of
    this host's class and processor, on Linux). Returns its :class:`FMUDescription`."""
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
        description = describe_model(root, label, limits)
        if binary:
            _check_binary(label, z, names, description.fmi_version, description.model_identifier)
    return description


def check_fmu(path, limits: Limits = LIMITS, label: str | None = None) -> list:
    """Check an ``.fmu`` as :func:`describe_fmu` does; returns its variables' names (FMI 3.0 array
    elements too, named as FMI 2.0 scalars: ``phi[1,2]``)."""
    return list(describe_fmu(path, limits, label).variables)


def library_path(folder, description: FMUDescription) -> Path:
    """The binary a host loads from the extracted FMU ``folder``: derived only from the checked
    model identifier, and refused unless it is a file inside ``folder``."""
    import fmpy

    if not C_IDENTIFIER.match(description.model_identifier or ""):
        raise PackageError(f"modelIdentifier {description.model_identifier!r} is not a C identifier")
    plat = fmpy.platform_tuple if description.fmi_version == 3 else fmpy.platform
    root = Path(folder).resolve()
    lib = (root / "binaries" / plat / f"{description.model_identifier}{fmpy.sharedLibraryExtension}").resolve()
    if root not in lib.parents or not lib.is_file():
        raise PackageError(f"{Path(folder).name}: binary {lib.relative_to(root) if root in lib.parents else lib} "
                           "is not a file inside the FMU")
    return lib


def resolve_reference(package: str, what: str, source, folder: Path) -> Path:
    """The file a ``source`` attribute of the package names (``what`` says whose, for messages:
    ``component 'plant'``, ``a parameter binding of 'plant'``): a relative path, without a URI
    scheme or ``..``, of a file inside the extracted package ``folder``; :class:`PackageError` else."""
    if not source:
        raise PackageError(f"{package}: {what} has no source")
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:", source):
        raise PackageError(f"{package}: {what}: source {source!r} is a URI, not a file inside the package")
    rel = unquote(source)
    if "\\" in rel or rel.startswith("/") or ".." in [p for p in rel.split("/")] or _CONTROL.search(rel):
        raise PackageError(f"{package}: {what}: source {source!r} is outside the package")
    target = (folder / rel).resolve()
    if folder.resolve() not in target.parents or not target.is_file():
        raise PackageError(f"{package}: {what}: source {source!r} is not in the package")
    return target


def resolve_source(package: str, component: str, source, folder: Path) -> Path:
    """The file of a component's ``source`` inside the extracted package ``folder``."""
    return resolve_reference(package, f"component {component!r}", source, folder)


def check_xml_members(folder: Path, package: str, limits: Limits = LIMITS) -> None:
    """Parse every XML file of an extracted package (entities refused); FMUs are checked apart."""
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.suffix.lower() in _XML_SUFFIXES:
            parse_xml(path, f"{package}: member '{path.relative_to(folder).as_posix()}'", limits)
