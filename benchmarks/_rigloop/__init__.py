"""The measurements of ``benchmarks/bench_rig_loop.py``, one module per part: :mod:`.common`
(settings shared by every part), :mod:`.emulator`, :mod:`.clocks`, :mod:`.measure` (one run and
its figures), :mod:`.report` (the tables), :mod:`.helpers` (the helper processes) and
:mod:`.toggled` (``--ab-blocks``). The benchmark script is the entry point: its helper
processes are started as ``python benchmarks/bench_rig_loop.py --serve-...``."""
