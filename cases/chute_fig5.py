"""Chute, paper figure 5: c(z, a) at z = -0.9, -0.5, -0.1 for several log-normal widths sigma.

Gamma = 100, log-normal by volume (eq. 3.8) truncated to exp(-3 sigma) <= a/d0 <= exp(3 sigma),
linear profile, long chute (flux constraint, eq. 3.7). A sweep of chute_lognormal over sigma
(fipy_seg.sweep): one folder per sigma under sweep/, an index.csv, then the panels.
Runtime: a few seconds.
Run: python cases/chute_fig5.py   (writes out/chute_fig5/)
"""

from pathlib import Path

from fipy_seg.casekit import lognormal_sweep_figure
from fipy_seg.casekit import main as case_main

DEFAULTS = dict(sigmas=(0.1, 0.2, 0.4, 0.6), Gamma=100.0, bins=50, cells=None,
                constraint="flux", executor="process", workers=2)
QUICK = dict(bins=12, cells=40)


def run(out: Path, sigmas, Gamma, bins, cells, constraint, executor, workers) -> dict:
    fixed = dict(Gamma=Gamma, bins=bins, cells=cells, constraint=constraint)
    return lognormal_sweep_figure(Path(__file__).with_name("chute_lognormal.py"), out, "sigma",
                                  sigmas, fixed, executor, workers, "fig5.png")


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "chute_fig5", __doc__)
