"""``dsim bench``: the options here, the benchmarks in ``destruction_sim.bench.suite``.

    dsim bench [--quick] [--out DIR] [--only table1,yade,scaling,graph,startup]
    python -m destruction_sim.cli.bench --quick --out DIR
"""
from __future__ import annotations

import sys

from destruction_sim.bench import SECTIONS, add_arguments

__all__ = ["SECTIONS", "add_arguments", "run", "main"]


def run(args) -> int:
    from destruction_sim.bench import suite  # deferred: the kernels and rclpy load in seconds; only bench needs them
    return suite.run(args)


def main(argv=None) -> int:
    from destruction_sim.bench import suite  # deferred: as in run()
    return suite.main(argv)


if __name__ == "__main__":
    sys.exit(main())
