# Optuna's TPE over the tuner's log-gain box, minimising the tuner's training objective: the
# gradient-free baseline a Hydra user would run (needs the optuna extra: pip install -e '.[optuna]').
#   python -m fjtune tune -m +experiment=two_link hydra/sweeper=fjtune_optuna tune.mode=evaluate
# Each trial is one job of `tune tune.mode=evaluate` at the gains tune.at.*; the job returns the
# training objective (tune.train_seeds draws over tune.t_end, normalised at the start, a missed
# hard goal as a penalty) and Optuna minimises it. The space and the budget are computed from the
# composed config by resolvers (fjtune.verbs.tune.register): each gain log-uniform on
# [tune.lower_factor, tune.upper_factor] x its start (or tune.lower/upper), null where frozen;
# n_trials = tune.steps x (1 + free gains), the tuner's budget in forward runs. Override with
# hydra.sweeper.n_trials=N, or a dimension on the command line: tune.at.k1='tag(log, interval(1, 5))'.
# The best trial: optimization_results.yaml in the sweep dir; each trial's record: JOB/evaluate.json.
defaults:
  - optuna
  - _self_

direction: minimize
n_trials: ${fjtune.tune_budget:}
n_jobs: 1  # one trial at a time: each is sampled knowing every result before it (sequential TPE)
sampler:
  seed: ${seed}
params:
  tune.at.k1: ${fjtune.tune_box:k1}
  tune.at.k2: ${fjtune.tune_box:k2}
  tune.at.k01: ${fjtune.tune_box:k01}
  tune.at.k3: ${fjtune.tune_box:k3}
  tune.at.k4: ${fjtune.tune_box:k4}
  tune.at.k02: ${fjtune.tune_box:k02}
