"""Shared fixtures: FMUs are built once per test session into a temporary folder.

The quick tests against references written without the model (closed forms, the scalar friction
ODE, the paper's control law from its equations, MuJoCo) run first, in :data:`RUN_FIRST`'s order,
so that ``pytest -x`` stops on an error in the physics or the control law within about a minute
instead of after the command-line and packaging tests. Every test still runs; only the order changes.
"""
import pytest

from harness.build import build_plant

#: Node-id prefixes of the tests that run first, cheapest first (seconds each on a loaded 2-core
#: machine, measured with ``--durations``: 1.5, 2.8, 6, 4.5, 2.5, 10, 11.5). Together they see a
#: wrong gain, time scale or sign of the control law; the Stribeck curve's shape and levels, the
#: friction's sign and stiffness; the damping, stiffness, masses and inertias of each link, their
#: placement and the second-order tip frame; and gravity.
RUN_FIRST = (
    "tests/test_controller_reference.py::",
    "tests/test_dissipation.py::test_friction_at_constant_speed_is_the_stribeck_curve",
    "tests/test_dissipation.py::test_the_rotor_follows_the_scalar_friction_ode",
    "tests/test_dissipation.py::test_every_mode_of_a_four_bar_link_decays_as_the_linearized_chain_says",
    "tests/test_dissipation.py::test_one_bar_free_decay_has_the_frequency_and_decrement_of_the_closed_form",
    "tests/test_mujoco.py::test_the_linearized_plant_has_the_poles_of_mujocos_chain",
    "tests/test_mujoco.py::test_fmu_and_mujoco_agree_under_gravity",
)


def _first_rank(nodeid: str) -> int:
    return next((k for k, prefix in enumerate(RUN_FIRST) if nodeid.startswith(prefix)), len(RUN_FIRST))


def pytest_collection_modifyitems(session, config, items):
    # a stable sort: the rest keep pytest's order
    items.sort(key=lambda item: _first_rank(item.nodeid))


@pytest.fixture
def own_build_cache(tmp_path, monkeypatch):
    """A build cache of the test's own (no guard or binary built before is found), the kernels'
    machine code where it always is: a temporary ``XDG_CACHE_HOME`` alone would move that too,
    and every process would compile the kernels again (a minute for the FMI 3.0 fallback test,
    most of the unguarded fuzz campaign's 19 to 51 s)."""
    import os

    from fmu_src.kernels.runtime import cache_dir

    monkeypatch.setenv("NUMBA_CACHE_DIR", os.path.dirname(cache_dir()))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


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
