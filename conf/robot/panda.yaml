# Franka Emika Panda, 7 joints, imported from the URDF that example-robot-data ships
# (example-robot-data 6.0.0, robots/panda_description/urdf/panda.urdf; its inertial values are
# the ones of Franka's franka_ros description) with
#   python -m fjtune robot import .../panda.urdf --name panda \
#     --stiffness 10000,10000,10000,10000,5000,5000,5000 \
#     --motor-inertia 0.5,0.5,0.5,0.5,0.2,0.2,0.2 --damping 5,5,5,5,2,2,2
# The chain runs panda_link0 -> panda_link7; the hand, its TCP frame and both fingers (prismatic,
# held at zero) are merged into link 7, as Pinocchio's buildReducedModel merges them.
# Elastic-joint numbers (a URDF has none): representative of harmonic-drive lightweight arms, not
# identified for the Panda. Joint stiffness of the order of 10^4 N m/rad for the large joints
# and a few 10^3 for the wrist is what the torque-controlled DLR/KUKA LWR literature reports
# (Albu-Schaeffer, Ott & Hirzinger, Int. J. Robotics Research 26(1), 2007, on the LWR-III);
# J is a rotor inertia reflected through a gear ratio near 100 (about 5e-5 kg m^2 * 100^2), B a
# viscous gear damping of a few N m s/rad. Replace them with identified values where known.
# Masses m1..m7 are parameters (unperturbed here); no delayed terms, no disturbances.
# The engine's step on this 7-joint chain (recursive Newton-Euler) compiles for minutes the first
# time (docs/performance.md, "Serial chains by Newton-Euler"); conf/experiment/panda.yaml runs it.
name: panda
source: 'Franka Emika Panda: links, frames, masses and inertias from example-robot-data 6.0.0''s panda.urdf (panda_link0 to panda_link7, hand and fingers merged into link 7); K, J, B representative of harmonic-drive lightweight arms, not identified for the Panda (see the comment above)'
n: 7
parameters:
  m1: 4.970684
  m2: 0.646926
  m3: 3.228604
  m4: 3.587895
  m5: 1.225946
  m6: 1.666555
  m7: 1.4955219999999998
  K1: 10000.0
  K2: 10000.0
  K3: 10000.0
  K4: 10000.0
  K5: 5000.0
  K6: 5000.0
  K7: 5000.0
  J1: 0.5
  J2: 0.5
  J3: 0.5
  J4: 0.5
  J5: 0.2
  J6: 0.2
  J7: 0.2
  B1: 5.0
  B2: 5.0
  B3: 5.0
  B4: 5.0
  B5: 2.0
  B6: 2.0
  B7: 2.0
joints:
  stiffness: [K1, K2, K3, K4, K5, K6, K7]
  motor_inertia: [J1, J2, J3, J4, J5, J6, J7]
  damping: [B1, B2, B3, B4, B5, B6, B7]
links:
  chain:
    gravity: [0.0, 0.0, -9.81]
    joints:
    - origin:
        xyz: [0.0, 0.0, 0.333]
        rpy: [0.0, 0.0, 0.0]
      axis: [0.0, 0.0, 1.0]
      link:
        mass: m1
        com: [0.003875, 0.002081, -0.04762]
        inertia: [0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169]
    - origin:
        xyz: [0.0, 0.0, 0.0]
        rpy: [-1.5707963267948966, 0.0, 0.0]
      axis: [0.0, 0.0, 1.0]
      link:
        mass: m2
        com: [-0.003141, -0.028719999999999996, 0.0034949999999999994]
        inertia: [0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704]
    - origin:
        xyz: [0.0, -0.316, 0.0]
        rpy: [1.5707963267948966, 0.0, 0.0]
      axis: [0.0, 0.0, 1.0]
      link:
        mass: m3
        com: [0.027518, 0.03925200000000001, -0.066502]
        inertia: [0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805]
    - origin:
        xyz: [0.0825, 0.0, 0.0]
        rpy: [1.5707963267948966, 0.0, 0.0]
      axis: [0.0, 0.0, 1.0]
      link:
        mass: m4
        com: [-0.05317, 0.104419, 0.027454]
        inertia: [0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641]
    - origin:
        xyz: [-0.0825, 0.384, 0.0]
        rpy: [-1.5707963267948966, 0.0, 0.0]
      axis: [0.0, 0.0, 1.0]
      link:
        mass: m5
        com: [-0.011953, 0.041065, -0.038437]
        inertia: [0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229]
    - origin:
        xyz: [0.0, 0.0, 0.0]
        rpy: [1.5707963267948966, 0.0, 0.0]
      axis: [0.0, 0.0, 1.0]
      link:
        mass: m6
        com: [0.060149, -0.014117, -0.010517000000000002]
        inertia: [0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341]
    - origin:
        xyz: [0.088, 0.0, 0.0]
        rpy: [1.5707963267948966, 0.0, 0.0]
      axis: [0.0, 0.0, 1.0]
      link:
        mass: m7
        com: [0.0017208742976286557, 0.0013603544171612299, 0.1004852811486558]
        inertia: [0.01652985371263463, 0.014107248642161837, 0.006676955556640956, 0.0003948922971191777, -0.0007066957106145017, -0.0010511053270467077]
workspace:
- [-2.8973, 2.8973]
- [-1.7628, 1.7628]
- [-2.8973, 2.8973]
- [-3.0718, -0.0698]
- [-2.8973, 2.8973]
- [-0.0175, 3.7525]
- [-2.8973, 2.8973]
