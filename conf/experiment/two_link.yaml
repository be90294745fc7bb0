# @package _global_
# Example 4.2, observer-based controller (Figure 5); qr = [sin(t)/2, 1/2 - cos(t)/2].
name: two_link
plant:
  robot: two_link
  tau1: 1.0
  tau2: 2.0
gains: {k1: 2.0, k2: 10.0, k01: 20.0, k3: 30.0, k4: 40.0, k02: 60.0}
init: {q1: [0.0, 0.0], q1d: [0.0, 0.0], q2: [0.0, 0.0], q2d: [0.0, 0.0], eta10: [0.0, 0.0], eta20: [0.0, 0.0]}
reference: {omega: 1.0, amplitude: [0.5, 0.5], phase: [0.0, -1.5707963267948966], offset: [0.0, 0.5]}
controller: {kind: observer}
