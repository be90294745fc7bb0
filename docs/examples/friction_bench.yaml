# A one-joint flexible bench with joint friction (copy and edit): the numbers of
# conf/robot/quanser_flexible_joint.yaml (Quanser's rotary flexible joint on the SRV02) with
# Coulomb friction on both sides. The friction numbers are ILLUSTRATIVE, not measured: Quanser's
# models give only the viscous Beq; identify Fc on your own bench (a slow torque ramp until it moves).
name: friction_bench
source: "Quanser Rotary Flexible Joint + SRV02 (high gear) as in conf/robot/quanser_flexible_joint.yaml; friction levels illustrative (not from a data sheet)"
n: 1
parameters:
  m1: 0.094
  K1: {nominal: 1.248, amp: 0.05, freq: 1.0}
  J1: 2.087e-3
  B1: 0.015
  Fcm: {nominal: 0.01, amp: 0.002, freq: 0.5}   # motor-side Coulomb level (N m), perturbed +-20 %
  Fcl: 0.002                                     # link-side Coulomb level at the arm's hub (N m)
  vs: 1.0e-3                                     # smoothing width (rad/s): "at rest" below this
joints:
  stiffness: [K1]
  motor_inertia: [J1]
  damping: [B1]                  # the SRV02's viscous Beq stays the motor's damping B
links:
  chain:
    gravity: [0.0, 0.0, -9.81]
    joints:
    - origin: {xyz: [0.0, 0.0, 0.0], rpy: [0.0, 0.0, 0.0]}
      axis: [0.0, 0.0, 1.0]
      link: {mass: m1, com: [0.182664, 0.0, 0.0], inertia: [0.0, 0.0, 0.000757345, 0.0, 0.0, 0.0]}
friction:                        # f = coulomb * tanh(v / width) + viscous * v, against the motion
  motor: {coulomb: [Fcm], width: [vs]}
  link: {coulomb: [Fcl], viscous: [0.0], width: [vs]}
# no delayed terms (H1 = H2 = 0), so the A6 bounds are 0 and `check` can evaluate Theorem 3.1
h_bounds: {B11: "0", B12: "0", B21: "0", B22: "0", B23: "0", B24: "0"}
