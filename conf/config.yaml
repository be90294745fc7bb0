# fjtune's root config. Select an experiment with +experiment=NAME; every key below is typed
# and range-checked by the structured schema in fjtune/config.py.
defaults:
  - fjtune_schema
  - _self_

name: ???

hydra:
  run:
    dir: results/runs/${hydra:job.name}/${name}/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:
    dir: results/runs/multirun/${hydra:job.name}/${name}/${now:%Y-%m-%d_%H-%M-%S-%f}
    subdir: ${hydra:job.num}
  job:
    chdir: false
