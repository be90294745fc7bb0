# The two outer-loop gains on a 5 x 5 log grid, nominal plant only (a heat map).
name: gain_grid
axes:
  - {key: gains.k2, start: 2.5, stop: 40.0, num: 5, log: true}
  - {key: gains.k4, start: 15.0, stop: 240.0, num: 5, log: true}
seeds: 0
