# @package _global_
# Franka Emika Panda (conf/robot/panda.yaml, 7 elastic joints) about its "ready" pose, each joint
# tracking 0.1 sin t about it. Gains: the paper's two-link ones (conf/experiment/two_link.yaml),
# not tuned for this arm; a one-second simulate stays bounded (status ok) with them.
name: panda
plant:
  robot: panda
gains: {k1: 2.0, k2: 10.0, k01: 20.0, k3: 30.0, k4: 40.0, k02: 60.0}
init: {q1: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483], q1d: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], q2: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483], q2d: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], eta10: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], eta20: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}
reference: {omega: 1.0, amplitude: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1], phase: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], offset: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]}
controller: {kind: observer}
