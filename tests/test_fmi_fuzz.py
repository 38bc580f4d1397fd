"""Random FMI call sequences on both FMUs, each in a child process: no crash, no hang, no NaN
after an OK status, the host left as it was (harness.testing.fmi_fuzz). ``benchmarks/fuzz_fmi.py`` runs
the long campaigns."""
import warnings

import pytest

from harness.build import GuardMissingWarning, build_plant
from harness.testing.fmi_fuzz import OUTCOMES, campaign, extracted

SEQUENCES_PER_FMU = 40  # 80 in all; the campaign of docs/interop.md ran 2000 per FMU


@pytest.fixture(scope="module")
def fuzz_targets(system_2x4, fmu_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    other = extracted(build_plant(1, 3, "paper", fmu_dir), root / "other")
    return {"plant": (extracted(system_2x4["plant"], root / "plant"), other),
            "controller": (extracted(system_2x4["controller"], root / "controller"), other)}


def test_fuzzed_call_sequences_neither_crash_nor_hang_nor_return_nan(fuzz_targets):
    result = campaign(fuzz_targets, range(SEQUENCES_PER_FMU), workers=2, timeout=120)
    print(f"\n{result['counts']}, {result['calls']} calls in {result['seconds']:.0f} s")
    bad = [f"{f['fmu']} seed {f['seed']}: {f['outcome']} ({f['detail'][:300]})" for f in result["failures"]]
    assert not bad, "\n".join(bad)
    for name in fuzz_targets:
        assert result["counts"][name]["ok"] == SEQUENCES_PER_FMU
    assert result["calls"] > 2 * SEQUENCES_PER_FMU * 25  # the sequences ran, call after call


def test_the_fuzzer_finds_the_crashes_of_an_fmu_without_the_guard(fuzz_targets, tmp_path, monkeypatch, own_build_cache):
    """Without a C compiler the build falls back to pythonfmu's own binary, and says so; the same
    fuzzer then crashes it (what it exists to catch)."""
    monkeypatch.setenv("FLEXARM_CC", "/bin/false")  # compiling fails: no guard
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fmu = build_plant(2, 4, "paper", tmp_path)
    assert any(issubclass(w.category, GuardMissingWarning) for w in caught)
    bare = extracted(fmu, tmp_path / "bare")
    assert not (bare / "binaries" / "linux64" / "pythonfmu-export.so").exists()
    result = campaign({"bare plant": (bare, fuzz_targets["plant"][1])}, range(8), workers=2, timeout=120)
    counts = result["counts"]["bare plant"]
    assert set(counts) == set(OUTCOMES) and counts["crash"] + counts["nan"] >= 1, counts
