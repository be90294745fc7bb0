# A planar 3-link arm with elastic joints, a third link beyond the paper's examples:
# uniform rods of 6, 4, 3 kg and 1, 1, 0.8 m, K = 100 N m/rad per joint, and the motor inertia
# J = 1 and damping B = 0.9 of Chang & Wu's Example 4.2 (the paper's two-link arm).
# The arm moves in a vertical plane: joints about z, each rod along its frame's x, gravity -y,
# so q = 0 is the arm stretched horizontally (the textbook planar-elbow convention, Spong,
# Hutchinson & Vidyasagar, Robot Modeling and Control, sec. 7.4; relative joint angles).
# Perturbations as Example 4.2's: masses 0.1 sin t, stiffnesses 2 cos t, J 0.1 sin 0.5t,
# B 0.1 cos 0.5t. No delayed terms and no disturbances: the paper's H1, H2, d1, d2 are written
# for its two-link arm; this arm asks only whether the gains stabilise a third link.
# The links as a serial chain: the engine takes M, C q' + G and the feedforward from recursive
# Newton-Euler (tests/data/planar_3link_expressions.yaml is the same arm as SymPy-expanded
# expressions; tests/test_robots.py checks they agree).
name: planar_3link
source: "Uniform-rod planar 3-link arm (masses 6, 4, 3 kg; lengths 1, 1, 0.8 m; K = 100 N m/rad); J = 1, B = 0.9 from Chang & Wu, Example 4.2"
n: 3
parameters:
  m1: {nominal: 6.0, amp: 0.1, freq: 1.0}
  m2: {nominal: 4.0, amp: 0.1, freq: 1.0}
  m3: {nominal: 3.0, amp: 0.1, freq: 1.0}
  l1: 1.0
  l2: 1.0
  l3: 0.8
  g: 9.81
  K1: {nominal: 100.0, amp: 2.0, freq: 1.0, phase: 1.5707963267948966}
  K2: {nominal: 100.0, amp: 2.0, freq: 1.0, phase: 1.5707963267948966}
  K3: {nominal: 100.0, amp: 2.0, freq: 1.0, phase: 1.5707963267948966}
  J1: {nominal: 1.0, amp: 0.1, freq: 0.5}
  J2: {nominal: 1.0, amp: 0.1, freq: 0.5}
  J3: {nominal: 1.0, amp: 0.1, freq: 0.5}
  B1: {nominal: 0.9, amp: 0.1, freq: 0.5, phase: 1.5707963267948966}
  B2: {nominal: 0.9, amp: 0.1, freq: 0.5, phase: 1.5707963267948966}
  B3: {nominal: 0.9, amp: 0.1, freq: 0.5, phase: 1.5707963267948966}
joints:
  stiffness: [K1, K2, K3]
  motor_inertia: [J1, J2, J3]
  damping: [B1, B2, B3]
links:
  chain:
    gravity: [0.0, "-g", 0.0]
    joints:
    - origin: {xyz: [0.0, 0.0, 0.0], rpy: [0.0, 0.0, 0.0]}
      axis: [0.0, 0.0, 1.0]
      link: {mass: m1, com: ["l1/2", 0.0, 0.0], inertia: [0.0, "m1*l1**2/12", "m1*l1**2/12", 0.0, 0.0, 0.0]}
    - origin: {xyz: [l1, 0.0, 0.0], rpy: [0.0, 0.0, 0.0]}
      axis: [0.0, 0.0, 1.0]
      link: {mass: m2, com: ["l2/2", 0.0, 0.0], inertia: [0.0, "m2*l2**2/12", "m2*l2**2/12", 0.0, 0.0, 0.0]}
    - origin: {xyz: [l2, 0.0, 0.0], rpy: [0.0, 0.0, 0.0]}
      axis: [0.0, 0.0, 1.0]
      link: {mass: m3, com: ["l3/2", 0.0, 0.0], inertia: [0.0, "m3*l3**2/12", "m3*l3**2/12", 0.0, 0.0, 0.0]}
