"""Studies of a gait: each runs the evaluation layer (reflexjax.evaluate) and writes figures, tables and CSV.

* ``report``: the gait-cycle report and ``reflexjax demo`` (spec §8, Figs 4–5; docs/report.md)
* ``render``: the MP4 of a traced run
* ``robustness``: rough-terrain survival and pelvis pushes (Table 1; docs/robustness.md)
* ``analysis``: reflex-module contributions and epidural stimulation (Figs 6, 8; docs/experiments.md)
* ``results``: the behaviour table of spec §8 from result folders (docs/results_table.md)
* ``output``: what they share: output folders, CSV, figures, "ours beside the paper" numbers
"""
