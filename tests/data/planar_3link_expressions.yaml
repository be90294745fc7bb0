# A planar 3-link arm with elastic joints as SymPy-expanded expressions (test data: the shipped
# conf/robot/planar_3link.yaml is the same arm as a serial chain):
# uniform rods of 6, 4, 3 kg and 1, 1, 0.8 m, K = 100 N m/rad per joint, and the motor inertia
# J = 1 and damping B = 0.9 of Chang & Wu's Example 4.2 (the paper's two-link arm).
# The arm moves in a vertical plane: joints about z, each rod along its frame's x, gravity -y,
# so q = 0 is the arm stretched horizontally (the textbook planar-elbow convention, Spong,
# Hutchinson & Vidyasagar, Robot Modeling and Control, sec. 7.4; relative joint angles).
# Perturbations as Example 4.2's: masses 0.1 sin t, stiffnesses 2 cos t, J 0.1 sin 0.5t,
# B 0.1 cos 0.5t. No delayed terms and no disturbances: the paper's H1, H2, d1, d2 are written
# for its two-link arm; this arm asks only whether the gains stabilise a third link.
name: planar_3link_expressions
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
  # M and G of the chain in tests/data/planar_3link_chain.yaml (rods along each frame's x, joints
  # about z, gravity -y), expanded by SymPy from the rods' kinetic and potential energy;
  # tests/test_robots.py checks them against the chain's derivation at random configurations.
  inertia:
  - ["l1**2*m1/3 + l1**2*m2 + l1**2*m3 + l1*l2*m2*cos(q2) + 2*l1*l2*m3*cos(q2) + l1*l3*m3*cos(q2 + q3) + l2**2*m2/3 + l2**2*m3 + l2*l3*m3*cos(q3) + l3**2*m3/3", "l1*l2*m2*cos(q2)/2 + l1*l2*m3*cos(q2) + l1*l3*m3*cos(q2 + q3)/2 + l2**2*m2/3 + l2**2*m3 + l2*l3*m3*cos(q3) + l3**2*m3/3", "l3*m3*(3*l1*cos(q2 + q3) + 3*l2*cos(q3) + 2*l3)/6"]
  - ["l1*l2*m2*cos(q2)/2 + l1*l2*m3*cos(q2) + l1*l3*m3*cos(q2 + q3)/2 + l2**2*m2/3 + l2**2*m3 + l2*l3*m3*cos(q3) + l3**2*m3/3", "l2**2*m2/3 + l2**2*m3 + l2*l3*m3*cos(q3) + l3**2*m3/3", "l3*m3*(3*l2*cos(q3) + 2*l3)/6"]
  - ["l3*m3*(3*l1*cos(q2 + q3) + 3*l2*cos(q3) + 2*l3)/6", "l3*m3*(3*l2*cos(q3) + 2*l3)/6", "l3**2*m3/3"]
  gravity:
  - "g*(l1*m1*cos(q1) + m2*(2*l1*cos(q1) + l2*cos(q1 + q2)) + m3*(2*l1*cos(q1) + 2*l2*cos(q1 + q2) + l3*cos(q1 + q2 + q3)))/2"
  - "g*(l2*m2*cos(q1 + q2) + m3*(2*l2*cos(q1 + q2) + l3*cos(q1 + q2 + q3)))/2"
  - "g*l3*m3*cos(q1 + q2 + q3)/2"
