"""agv_bringup: running the whole ATS/AGV stack.

``closed_loop`` composes the pure cores in one process without DDS (sweeps, tuning, and the
reference the node graph is compared against); the graph runner, recorder, inspector and
evaluator build on it and on the node executables.
"""
