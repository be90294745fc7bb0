# @package _global_
# Example 4.1 comparison run: every perturbation, H1, H2, d1, d2 set to zero (Figure 2f-h).
defaults:
  - single_link
  - override /sweep: gain_grid  # nothing random to draw: a deterministic gain grid
  - _self_
name: single_link_nominal
uncertainty: {perturbation_scale: 0.0, delayed_term_scale: 0.0, disturbance_scale: 0.0}
