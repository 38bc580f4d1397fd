"""Random FMI 3.0 call sequences on both FMI 3.0 twins, each in a child process: no crash, no hang,
no Real that is not finite after fmi3OK, the host left as it was (harness.testing.fmi3_fuzz).
``benchmarks/fuzz_fmi.py --fmi-version 3`` runs more, and ``--misuse`` what only a guard could survive."""
import pytest

from harness.testing.fmi3_fuzz import campaign

pytest.importorskip("pythonfmu3")

SEQUENCES_PER_FMU = 40  # 80 in all; the campaign of docs/interop.md ran 2000 per FMU


def test_fmi3_fuzzed_call_sequences_neither_crash_nor_hang_nor_return_nan(fmi3_fuzz_targets):
    result = campaign(fmi3_fuzz_targets, range(SEQUENCES_PER_FMU), workers=2, timeout=120)
    print(f"\n{result['counts']}, {result['calls']} calls in {result['seconds']:.0f} s")
    bad = [f"{f['fmu']} seed {f['seed']}: {f['outcome']} ({f['detail'][:300]})" for f in result["failures"]]
    assert not bad, "\n".join(bad)
    for name in fmi3_fuzz_targets:
        assert result["counts"][name]["ok"] == SEQUENCES_PER_FMU
    assert result["calls"] > 2 * SEQUENCES_PER_FMU * 25  # the sequences ran, call after call
