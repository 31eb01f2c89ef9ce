"""The benchmarks, importable from the installed package (``dsim bench`` needs no checkout).

* ``suite``: ``dsim bench``, every section in one run -> bench.json, bench.md.
* ``report``: bench.json -> docs/benchmarks.md (machine, date, command, the latest figures).
* ``bench_edem``, ``bench_debris_dust``, ``bench_render``, ``bench_graph``, ``bench_transport``,
  ``bench_activity`` (sleeping elements against full integration), ``bench_outcome``:
  one part each, also runnable alone (``python -m destruction_sim.bench.bench_edem``);
  ``yade_wall.py`` is the Yade script of the EDEM comparison (run by ``yade``, never imported).

This module holds only the command-line options, so that ``dsim`` can offer them without
loading the kernels.
"""
SECTIONS = ("table1", "yade", "scaling", "graph", "startup", "activity")
# run only when named in --only: ensembles of whole runs take ~10 minutes (quick: ~1 minute)
OPTIONAL_SECTIONS = ("outcome",)


def add_arguments(parser):
    """The options of ``dsim bench`` (and ``python -m destruction_sim.bench.suite``)."""
    parser.add_argument("--quick", action="store_true", help="every section at its smallest size (harness check)")
    parser.add_argument("--out", default="bench_out", help="output folder for bench.json and bench.md")
    parser.add_argument("--only", default=",".join(SECTIONS),
                        help=f"comma list of sections to run (default all: {','.join(SECTIONS)}; also {','.join(OPTIONAL_SECTIONS)}: the destruction outcome of perturbed runs, reference vs variants)")
    return parser
