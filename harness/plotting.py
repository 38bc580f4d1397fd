"""Small matplotlib helpers shared by the verification report, its sections and the sweep figures:
readable log axes, a figure as PNG bytes, an axis of counts, the width of a three-panel figure."""
from __future__ import annotations

import io
import math


def _log_label(v, pos=None) -> str:
    """A log axis' tick label: plain ("2", "50", "0.005") between 1e-3 and 1e4, else a power of ten."""
    if v <= 0:
        return ""
    if 1e-3 <= v < 1e4:
        return f"{v:g}"
    e = math.floor(math.log10(v) + 1e-9)
    m = round(v / 10.0 ** e, 6)
    return f"$10^{{{e}}}$" if m == 1 else f"${m:g}\\times10^{{{e}}}$"


def tidy_log_axes(fig) -> None:
    """Readable log axes on every panel of ``fig``: no labels on minor ticks (matplotlib labels
    them on short axes, where they overlap as "4x10^0 6x10^0"), and on an axis spanning less than
    two decades major ticks at 1, 2 and 5 times each power of ten, so that it keeps a few labels."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

    for ax in fig.axes:
        for axis, scale in ((ax.xaxis, ax.get_xscale()), (ax.yaxis, ax.get_yscale())):
            if scale != "log":
                continue
            lo, hi = sorted(axis.get_view_interval())
            if lo > 0 and math.log10(hi / lo) < 2 and not isinstance(axis.get_major_locator(), FixedLocator):
                axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
                axis.set_major_formatter(FuncFormatter(_log_label))
            axis.set_minor_formatter(NullFormatter())


def figure_png(fig) -> bytes:
    """``fig`` as PNG bytes at 100 dpi, log axes tidied (:func:`tidy_log_axes`); the figure is closed."""
    import matplotlib.pyplot as plt
    tidy_log_axes(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


#: Width (in) of a figure of three panels: at the report's 100 dpi it fits a 1400 px page.
THREE_PANELS = 13.0


def counts_axis(ax, counts) -> None:
    """A log x axis of counts (bars per link, N = 2, 4, 8, ...): one plain label at each count."""
    from matplotlib.ticker import NullFormatter

    counts = sorted({int(n) for n in counts})
    ax.set_xticks(counts, [str(n) for n in counts])
    ax.xaxis.set_minor_formatter(NullFormatter())
