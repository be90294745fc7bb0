# @package _global_
# Example 4.1 with the faster reference qr = sin 5t (Figure 3).
defaults:
  - single_link
  - _self_
name: single_link_fast
reference: {omega: 5.0}
