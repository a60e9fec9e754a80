"""Measurement helpers behind the benchmark scripts (`benchmarks/*.py`): each script parses its options,
calls these functions and prints; the helpers are importable (and tested) without the scripts.

Modules, one concept each:

- `timing`: medians of repeated calls, the results folder and its JSON files, the timing table;
- `cuts`: oblique cuts of an ellipsoid with their exact ground truth (features, L by finite differences);
- `accuracy`: column errors of an L̂ against a reference L, angles between normals, the local IBVS
  stability condition;
- `model_errors`: the paper's modelling errors (semi-axes, organ orientation and position);
- `interaction_study`: the measurements of `benchmarks/accuracy.py` (paper L̂, modelling errors, boundary form);
- `sixth_feature`, `egg_surface`, `conditioning`, `kinematic`, `basin`: the sixth-feature study of
  `benchmarks/features6.py` (candidates, the analytic egg, conditioning of L̂, the kinematic servo and its
  convergence domain);
- `normals_study`: cost and accuracy of the model-free normal estimator;
- `section_timing`, `bmode_study`, `robot_timing`, `math_timing`: section, B-mode, robot-side and servo-math
  timings (and the section and B-mode accuracy);
- `loop_timing`, `stage_timing`, `instrument`: the closed loop's real-time factor, its stages in isolation
  and inside an instrumented run;
- `runs`: one shipped scene run headless, with its summary;
- `sweep`, `sweep_stats`, `sweep_dask`: the Monte-Carlo sweep of the closed loop (Dask only in `sweep_dask`,
  imported when the sweep runs).

Nothing here is imported by `usvs` itself; the package's own modules never depend on it.
"""
