"""Shared fixtures: FMUs are built once per test session into a temporary folder."""
import pytest

from harness.build import build_plant


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fmus")


@pytest.fixture(scope="session")
def plant_2x4(fmu_dir):
    return build_plant(2, 4, "paper", fmu_dir)


@pytest.fixture(scope="session")
def system_2x4(fmu_dir, plant_2x4):
    """Both FMUs of the paper's topology and the default system .ssp: ``{"plant", "controller", "ssp"}``."""
    from harness.build import build_system

    return build_system(2, 4, "paper", fmu_dir, reuse=True)


@pytest.fixture(scope="session")
def system_2x4_fmi3(tmp_path_factory):
    """The FMI 3.0 twins of the paper's topology and their system: ``{"plant", "controller", "ssp"}``."""
    pytest.importorskip("pythonfmu3")
    from harness.build import build_system

    return build_system(2, 4, "paper", tmp_path_factory.mktemp("fmi3") / "fmus", fmi_version=3)


@pytest.fixture(scope="session")
def fmi3_fuzz_targets(tmp_path_factory, system_2x4_fmi3):
    """The FMI 3.0 twins (2x4 plant and controller) extracted for the fuzzers, each with another
    FMU (a 1x3 plant) whose states and blobs they try on it: ``{name: (folder, other folder)}``."""
    from harness.testing.fmi3_fuzz import extracted

    root = tmp_path_factory.mktemp("fmi3_fuzz")
    paths = system_2x4_fmi3
    other = extracted(build_plant(1, 3, "paper", root / "fmus", fmi_version=3), root / "other")
    return {name: (extracted(paths[name], root / name), other) for name in ("plant", "controller")}
