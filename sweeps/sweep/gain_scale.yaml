# All six gains times a common factor (log-spaced), 16 Monte-Carlo plants per factor: does the
# ultimate bound shrink as the gains grow, as Theorem 3.1 says, and where do loops fail?
name: gain_scale
axes:
  - {key: gains.scale, start: 0.25, stop: 4.0, num: 9, log: true}
seeds: 16
