# Robustness at the experiment's gains: 1000 random plants (distributions: montecarlo.*).
name: montecarlo
axes: []
seeds: 1000
