"""Packages from anyone (harness.engine.package): every crafted .ssp and .fmu below is refused by both
engines and by FMUInstance with a one-line error, and nothing is written outside the extraction
folder. The packages are made here, from the project's own system."""
import stat
import warnings
import zipfile
from pathlib import Path

import pytest

from harness.engine.fmu_instance import FMUInstance
from harness.engine.libcosim_engine import cosimulate_libcosim
from harness.engine.master import cosimulate
from harness.engine.package import PackageError, check_members, extract

SSD = "SystemStructure.ssd"


def _members(ssp):
    with zipfile.ZipFile(ssp) as z:
        return [(i, z.read(i)) for i in z.infolist()]


def _write(path, members, extra=()):
    """A zip at ``path`` with ``members`` ((ZipInfo or name, bytes)) and ``extra`` ((ZipInfo or name, bytes))."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a duplicate name is one of the crafted cases
        for info, data in list(members) + list(extra):
            z.writestr(info, data)
    return path


def _with_ssd(ssp, path, edit):
    members = [(i, edit(d.decode()).encode() if i.filename == SSD else d) for i, d in _members(ssp)]
    return _write(path, members)


def _info(name, mode):
    info = zipfile.ZipInfo(name)
    info.external_attr = mode << 16
    return info


LAUGHS = ('<?xml version="1.0"?>\n<!DOCTYPE lolz [<!ENTITY lol "lol">'
          + "".join(f'<!ENTITY lol{k} "{"&lol%s;" % ("" if k == 1 else k - 1) * 10}">' for k in range(1, 10))
          + ']>\n')


def crafted(ssp, tmp, outside):
    """``{case: (package path, text the error must contain)}``; ``outside`` is where an escaping
    member would land."""
    good = _members(ssp)
    fmu_name = next(i.filename for i, _ in good if i.filename.endswith(".fmu"))
    fmu_data = dict((i.filename, d) for i, d in good)[fmu_name]
    up = "../" * (len(tmp.parts) + 2)
    cases = {
        "zip-slip ../..": (_write(tmp / "slip.ssp", good, [(f"{up}{outside.relative_to('/')}/slip.txt", b"x")]),
                           "escapes the package"),
        "zip-slip resources/../..": (_write(tmp / "slip2.ssp", good,
                                            [(f"resources/{up}{outside.relative_to('/')}/slip2.txt", b"x")]),
                                     "escapes the package"),
        "absolute member": (_write(tmp / "abs.ssp", good, [(_info(str(outside / "abs.txt"), 0o100644), b"x")]),
                            "is an absolute path"),
        "symbolic link": (_write(tmp / "link.ssp", good, [(_info("resources/link", stat.S_IFLNK | 0o777), b"/etc")]),
                          "is a symbolic link"),
        "device file": (_write(tmp / "dev.ssp", good, [(_info("resources/dev", stat.S_IFCHR | 0o600), b"")]),
                        "is not a regular file"),
        "zip bomb": (_write(tmp / "bomb.ssp", good, [("resources/zeros.bin", bytes(32 << 20))]), "a zip bomb"),
        "duplicate member": (_write(tmp / "dup.ssp", good, [(SSD, b"<x/>")]), "appears twice"),
        "billion laughs": (_with_ssd(ssp, tmp / "laughs.ssp",
                                     lambda s: LAUGHS + s.split("?>", 1)[1].replace('name="FlexibleArmSystem', 'name="&lol9;', 1)),
                           "declares a DTD or entities"),
        "external entity": (_with_ssd(ssp, tmp / "xxe.ssp",
                                      lambda s: '<?xml version="1.0"?>\n<!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/hostname">]>\n'
                                      + s.split("?>", 1)[1].replace('name="FlexibleArmSystem', 'name="&e;', 1)),
                            "declares a DTD or entities"),
        "source outside the package": (_with_ssd(ssp, tmp / "out.ssp",
                                                 lambda s: s.replace(f'source="{fmu_name}"',
                                                                     f'source="../../../../{tmp}/other.fmu"', 1)),
                                       "is outside the package"),
        "absolute source": (_with_ssd(ssp, tmp / "abssrc.ssp",
                                      lambda s: s.replace(f'source="{fmu_name}"', f'source="{tmp}/other.fmu"', 1)),
                            "is outside the package"),
        "source URI": (_with_ssd(ssp, tmp / "uri.ssp",
                                 lambda s: s.replace(f'source="{fmu_name}"', f'source="file://{tmp}/other.fmu"', 1)),
                       "is a URI"),
        "missing FMU": (_with_ssd(ssp, tmp / "nofmu.ssp",
                                  lambda s: s.replace(f'source="{fmu_name}"', 'source="resources/missing.fmu"', 1)),
                        "is not in the package"),
        "unknown connector": (_with_ssd(ssp, tmp / "conn.ssp",
                                        lambda s: s.replace('startConnector="theta[1]"', 'startConnector="nope[1]"', 1)),
                              "has no variable 'nope[1]'"),
        "unknown component": (_with_ssd(ssp, tmp / "comp.ssp",
                                        lambda s: s.replace('startElement="plant"', 'startElement="ghost"', 1)),
                              "no component 'ghost'"),
        "malformed XML": (_with_ssd(ssp, tmp / "bad.ssp", lambda s: s.replace("</ssd:System>", "", 1)),
                          "not well-formed XML"),
        "missing SystemStructure.ssd": (_write(tmp / "nossd.ssp", [(i, d) for i, d in good if i.filename != SSD]),
                                        "has no SystemStructure.ssd"),
        "nested FMU with an escaping member": (
            _write(tmp / "nested.ssp", [(i, d) for i, d in good if i.filename != fmu_name],
                   [(fmu_name, _nested_fmu(fmu_data, tmp, f"{up}{outside.relative_to('/')}/nested.txt"))]),
            "escapes the package"),
        "not a zip": (_plain(tmp / "text.ssp"), "not a readable zip archive"),
    }
    data = (tmp / "slip.ssp").read_bytes()
    (tmp / "truncated.ssp").write_bytes(data[: len(data) // 2])
    cases["truncated zip"] = (tmp / "truncated.ssp", "not a readable zip archive")
    (tmp / "other.fmu").write_bytes(fmu_data)  # what the escaping sources point at
    return cases


def _nested_fmu(fmu_data, tmp, member):
    src = tmp / "inner_src.fmu"
    src.write_bytes(fmu_data)
    out = tmp / "inner.fmu"
    with zipfile.ZipFile(src) as z:
        _write(out, [(i, z.read(i)) for i in z.infolist()], [(member, b"x")])
    return out.read_bytes()


def _plain(path):
    path.write_text("not a package\n")
    return path


@pytest.fixture(scope="module")
def cases(system_2x4, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("crafted")
    outside = tmp_path_factory.mktemp("outside")
    return crafted(system_2x4["ssp"], tmp, outside), outside


def _case_ids():
    return ["zip-slip ../..", "zip-slip resources/../..", "absolute member", "symbolic link", "device file",
            "zip bomb", "duplicate member", "billion laughs", "external entity", "source outside the package",
            "absolute source", "source URI", "missing FMU", "unknown connector", "unknown component",
            "malformed XML", "missing SystemStructure.ssd", "nested FMU with an escaping member", "not a zip",
            "truncated zip"]


@pytest.mark.parametrize("engine", ["master", "libcosim"])
@pytest.mark.parametrize("case", _case_ids())
def test_both_engines_refuse_the_crafted_package(cases, tmp_path, engine, case):
    packages, outside = cases
    path, text = packages[case]
    before = sorted(outside.rglob("*"))
    with pytest.raises(PackageError) as err:
        if engine == "master":
            cosimulate(path, 0.01, 1e-3, work_dir=tmp_path / "work")
        else:
            cosimulate_libcosim(path, 0.01, 1e-3)
    message = str(err.value)
    assert text in message and "\n" not in message and message.startswith(path.name), message
    assert sorted(outside.rglob("*")) == before  # nothing written outside
    assert not any((Path("/") / p).exists() for p in ("slip.txt", "abs.txt", "nested.txt"))


def test_the_genuine_package_still_runs_in_both_engines(system_2x4):
    a = cosimulate(system_2x4["ssp"], 2e-4, 5e-5)
    b = cosimulate_libcosim(system_2x4["ssp"], 2e-4, 5e-5)
    assert len(a) == 5 and len(b) == 4


def test_an_fmu_with_an_escaping_member_is_refused_by_fmuinstance(system_2x4, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    data = system_2x4["plant"].read_bytes()
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(_nested_fmu(data, tmp_path, f"{'../' * (len(tmp_path.parts) + 2)}{str(outside)[1:]}/x.txt"))
    with pytest.raises(PackageError, match="escapes the package"):
        FMUInstance(bad, "bad")
    assert not list(outside.iterdir())
    laughs = tmp_path / "laughs.fmu"
    with zipfile.ZipFile(system_2x4["plant"]) as z:
        members = [(i, z.read(i)) for i in z.infolist()]
    members = [(i, (LAUGHS + d.decode().split("?>", 1)[1]).encode() if i.filename == "modelDescription.xml" else d)
               for i, d in members]
    _write(laughs, members)
    with pytest.raises(PackageError, match="declares a DTD or entities"):
        FMUInstance(laughs, "laughs")


def test_a_member_larger_than_its_header_says_stops_the_extraction(tmp_path):
    path = _write(tmp_path / "liar.zip", [("a.txt", b"y" * 5000)])
    data = bytearray(path.read_bytes())
    # the central directory's uncompressed size of a.txt, made smaller than the data
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("a.txt")
    cd = data.rfind(b"PK\x01\x02")
    data[cd + 24:cd + 28] = (100).to_bytes(4, "little")
    lh = data.find(b"PK\x03\x04")
    data[lh + 22:lh + 26] = (100).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    assert info.file_size == 5000
    check_members(path)  # the headers alone look fine
    with pytest.raises(PackageError, match="larger than its header says|cannot be read"):
        extract(path, tmp_path / "out")
