"""Reproduce the paper's figures and tables side by side with its numbers.

Usage::

    python scripts/reproduce_paper.py [--quick] [--out DIR] [--jobs N]

A thin wrapper around :func:`governors.paper.main` (also ``battery-env reproduce``): writes
PNG figures, ``REPORT.md`` and ``summary.json`` into DIR (default ``results/paper/``), caches
every run in ``DIR/cache`` and prints the headline table (paper vs ours).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from governors.paper import main  # noqa: E402

if __name__ == "__main__":
    main(prog="scripts/reproduce_paper.py")
