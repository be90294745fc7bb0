# @package _global_
# Franka Emika Panda (conf/robot/panda.yaml, 7 elastic joints) about its "ready" pose, each joint
# tracking 0.1 sin t about it. Gains: the paper's two-link ones (conf/experiment/two_link.yaml),
# not tuned for this arm: a 20 s simulate stays bounded (status ok, ultimate bound 0.028 rad,
# RMS torque 92 N m), but the loop linearised at its start is slowly unstable (spectral
# abscissa +0.14 1/s), and tune's first stage reached only -0.001 1/s, at its gain bounds, with
# RMS torques near 400 N m (docs/performance.md, "Tuning panda").
name: panda
plant:
  robot: panda
gains: {k1: 2.0, k2: 10.0, k01: 20.0, k3: 30.0, k4: 40.0, k02: 60.0}
init: {q1: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483], q1d: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], q2: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483], q2d: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], eta10: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], eta20: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}
reference: {omega: 1.0, amplitude: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1], phase: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], offset: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]}
controller: {kind: observer}
