# @package _global_
# Example 4.1, qr = sin t, all perturbations, delays and disturbances (Figure 2a-e).
name: single_link
plant:
  robot: single_link
  tau1: 1.0
  tau2: 2.0
gains: {k1: 2.0, k2: 10.0, k01: 20.0, k3: 40.0, k4: 60.0, k02: 80.0}
init: {q1: [0.5], q1d: [0.0], q2: [0.0], q2d: [0.0], eta10: [0.0], eta20: [0.0]}
reference: {omega: 1.0, amplitude: [1.0], phase: [0.0], offset: [0.0]}
controller: {kind: observer}
