"""Reproduce the paper's figures and tables side by side with its numbers.

Usage::

    python scripts/reproduce_paper.py [--quick] [--appendix {full,all}] [--out DIR] [--jobs N]
        [--backend {local,ray}]

A thin wrapper around :func:`governors.paper.main` (also ``battery-env reproduce``): writes
PNG figures, ``REPORT.md`` and ``summary.json`` into DIR (default ``results/paper/``), caches
every run in ``DIR/cache`` and prints the headline table (paper vs ours).

The default full run (218 simulations, about 960 CPU s: about 9 minutes on 2 idle cores) runs
some sensitivity variants' drive cycles at 1.4I only or not at all; ``--appendix all`` runs every
variant's drive cycles at every scale (313 more simulations, about twice the time). The
committed ``results/paper/REPORT.md`` is made with ``--appendix all``.

``--backend ray`` runs the simulations as Ray tasks (at most ``--jobs`` at once) on the cluster
named by ``RAY_ADDRESS``, or on a local Ray instance, instead of local worker processes; the
results are the same (:mod:`governors.paper.pool`; needs ``pip install "battery_env[ray]"``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from governors.paper import main  # noqa: E402

if __name__ == "__main__":
    main(prog="scripts/reproduce_paper.py")
