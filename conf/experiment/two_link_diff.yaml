# @package _global_
# Example 4.2 with the backward-difference baseline, T = 1 ms (Figure 6).
defaults:
  - two_link
  - _self_
name: two_link_diff
controller: {kind: difference, sample_time: 0.001}
