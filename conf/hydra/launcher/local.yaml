# Local parallel jobs for multiruns: python -m fjtune sweep -m hydra/launcher=local ...
# The joblib launcher (hydra-joblib-launcher) with loky worker processes. XLA already uses every
# core for one job's run, so parallel jobs mostly overlap their compiles and I/O: 2-4 workers
# is the useful range on a workstation (override with hydra.launcher.n_jobs=N). Compiled
# programs are shared between workers through JAX's persistent cache (.cache/jax).
defaults:
  - joblib
  - _self_

n_jobs: 2
prefer: processes
