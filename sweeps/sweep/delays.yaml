# Both input delays on a 5 x 5 grid (0 to 4 s), 8 Monte-Carlo plants per point.
name: delays
axes:
  - {key: plant.tau1, start: 0.0, stop: 4.0, num: 5}
  - {key: plant.tau2, start: 0.0, stop: 4.0, num: 5}
seeds: 8
