"""The umbrella of co3mandr: what spans processes.

The ``co3mandr`` command and its subcommands (:mod:`co3mandr.cli`), the local launcher
(:mod:`co3mandr.rig.launch`), the wire observer and the status client, the benchmarks
(:mod:`co3mandr.bench.qp`, :mod:`co3mandr.bench.loop`) and the in-process harness
(:mod:`co3mandr.bench.harness`). It may import every package; none imports it.
"""
