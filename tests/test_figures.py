"""The figures' legends: every curve of a short chain labelled, a few spread over a long one."""
from harness.figures import LEGEND_ENTRIES, legend_indices


def test_a_legend_labels_every_curve_up_to_its_limit():
    for n in (1, 2, 8, LEGEND_ENTRIES):
        assert legend_indices(n) == set(range(n))


def test_a_legend_of_many_curves_labels_the_limit_from_the_first_to_the_last():
    for n in (LEGEND_ENTRIES + 1, 64, 512):
        picked = legend_indices(n)
        assert len(picked) == LEGEND_ENTRIES
        assert {0, n - 1} <= picked <= set(range(n))
        gaps = sorted(b - a for a, b in zip(sorted(picked), sorted(picked)[1:]))
        assert gaps[-1] - gaps[0] <= 1  # spread evenly
