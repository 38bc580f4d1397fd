"""The tuning draws of ``flexarm compare``: the gain ranges of each law, its default gains, and the
seeded candidates of the two rounds (:func:`candidates`, then :func:`refined_candidates` about the
first round's winner). Every law gets the same procedure and the same number of draws."""
from __future__ import annotations

import math

#: Tuning ranges of each law's gains: name -> (low, high); a joint gain is the shoulder's, the elbow's
#: keeps the ratio of the law's default gains (``pd``: 0.4 and 1/3, the elbow carrying less).
GAIN_RANGES = {
    "energy": {"Kc": (1e3, 4e5), "Cc": (1.0, 3e3)},
    "energy-joints": {"Kc": (1e3, 4e5), "Cc": (1.0, 3e3)},
    "pd": {"Kp": (2.0, 200.0), "Kd": (0.05, 50.0)},
    "computed-torque": {"Kp": (1.0, 400.0), "Kd": (0.1, 60.0)},
    "composite": {"Kp": (1.0, 400.0), "Kd": (0.1, 60.0), "fast_gain": (0.03, 3.0)},
}


def gain_ranges(name: str) -> dict:
    from harness.controllers import controller_spec

    return GAIN_RANGES[controller_spec(name).base]


def candidates(name: str, budget: int, seed: int) -> list:
    """``budget`` gain sets of ``name``: its defaults first, then a Latin hypercube in the log of
    :data:`GAIN_RANGES` (seeded: the same draws for every rerun)."""
    default = default_gains(name)
    return ([default] + _hypercube(name, budget - 1, seed))[:budget]


def refined_candidates(name: str, centre: dict | None, count: int, seed: int) -> list:
    """The second round of the tuning: ``count`` gain sets of ``name`` drawn by a seeded Latin
    hypercube in a box about ``centre`` (the first round's winner) a quarter of each gain's log
    range wide on either side (shifted to stay inside the range); over the whole range again when
    the first round had no stable candidate (``centre`` None)."""
    if centre is None:
        return _hypercube(name, count, seed)
    ranges = gain_ranges(name)
    box = {}
    for k, (lo, hi) in ranges.items():
        c = centre[k][0] if isinstance(centre[k], list) else centre[k]
        half = 0.25 * (math.log(hi) - math.log(lo))
        a = min(max(math.log(c) - half, math.log(lo)), math.log(hi) - 2.0 * half)
        box[k] = (math.exp(a), math.exp(a + 2.0 * half))
    return _hypercube(name, count, seed, box)


def _hypercube(name: str, count: int, seed: int, box: dict | None = None) -> list:
    """``count`` gain sets, a seeded Latin hypercube in the log of ``box`` (default: the law's
    :data:`GAIN_RANGES`); a joint gain is drawn for the shoulder, the elbow keeps the default's ratio to it."""
    from scipy.stats import qmc

    ranges = box or gain_ranges(name)
    default = default_gains(name)
    out = []
    if count > 0:
        for row in qmc.LatinHypercube(d=len(ranges), seed=seed).random(count):
            g = {}
            for u, (k, (lo, hi)) in zip(row, ranges.items()):
                v = float(math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))))
                g[k] = [v, v * default[k][1] / default[k][0]] if isinstance(default[k], list) else v
            out.append(g)
    return out


def default_gains(name: str) -> dict:
    """The FMU's default gains of ``name`` (first joint's value)."""
    from harness.controllers import controller_spec
    from fmu_src.slaves.joint_controllers import DEFAULT_GAINS

    spec = controller_spec(name)
    if spec.energy:
        from harness.scenarios import SCENARIOS
        return {"Kc": SCENARIOS["straight"].Kc, "Cc": 1e3}
    (kp, kd) = DEFAULT_GAINS[spec.model]
    g = {"Kp": list(kp), "Kd": list(kd)}
    if spec.model == "CompositeControl":
        g["fast_gain"] = 1.0
    return g
