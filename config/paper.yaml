# Section 4 of "Neurodynamics- and observer-based distributed robust formation control
# for mobile robots": one virtual leader, three followers. Every value the paper leaves
# open is decided here and justified in docs/paper-notes.md.
scenario:
  name: paper
  duration: 30.0          # [s]
  control_period: 0.01    # [s] 100 Hz control
  plant_substeps: 10      # RK4 sub-steps per control step: 1 kHz plant
  seed: 1                 # communication-noise seed

# x0(t) = 1 + t, y0(t) = 4 + 0.5 cos(-pi/2 + t), travelled with v0 (1 - exp(-2 t)).
leader:
  trajectory: sinusoid
  origin: [1.0, 4.0]
  heading: 0.0
  speed: 1.0
  amplitude: 0.5
  frequency: 1.0
  phase: -1.5707963267948966
  speed_ramp: 2.0

robot:                    # identical robots, section 4
  m1: 0.36
  m2: 0.3892
  d1: 10.0
  d2: 0.0
  b: 0.75
  c: 0.135
  r: 0.15

# Slot of follower i = leader position - offset (eq 30). Initial headings: 0 (not given).
followers:
  - id: 1
    offset: [3.0, 0.0]
    initial_pose: [-3.0, 4.0, 0.0]
    leader_link: 1.0
    disturbance:
      delta1: {bias: 0.3, amplitude: 0.5, frequency: 0.5, phase: 0.0}
      delta2: {bias: 0.0, amplitude: 0.2, frequency: 0.8, phase: 0.0}
  - id: 2
    offset: [5.0, 4.0]
    initial_pose: [-8.0, -2.0, 0.0]
    leader_link: 0.0
    disturbance:
      delta1: {bias: -0.2, amplitude: 0.4, frequency: 0.6, phase: 1.0}
      delta2: {bias: 0.1, amplitude: 0.3, frequency: 0.5, phase: 2.0}
  - id: 3
    offset: [5.0, -4.0]
    initial_pose: [-7.0, 10.0, 0.0]
    leader_link: 0.0
    disturbance:
      delta1: {bias: 0.0, amplitude: 0.4, frequency: 0.4, phase: 2.0}
      delta2: {bias: -0.1, amplitude: 0.2, frequency: 0.7, phase: 1.0}

# Figure 1 is not described: only follower 1 hears the leader; all followers talk.
graph:
  adjacency:
    - [0, 1, 1]
    - [1, 0, 1]
    - [1, 1, 0]

# The printed k_a = 15, k_b = 5 (eq 4; Theorem 1 needs k_b >= 2.24 here) and k1..k5; the
# rest decided in docs/paper-notes.md: normalised consensus (each follower averages what it
# hears, the leader at least 90 % of it where heard), k_x = k_y = k_theta = 90 and
# alpha_min = T k_b / (0.9 - T k_a) = 0.0667, so that every sampled update is a convex
# combination (stable on any graph), the observer by bandwidth (poles near -12 and -4.4).
# Leaving out any group gives the gains designed for the period (core/design.py).
gains:
  estimator: {ka1: 15.0, ka2: 15.0, kb1: 5.0, kb2: 5.0, kx: 90.0, ky: 90.0, ktheta: 90.0,
              c: 1.0, alpha_min: 0.0667}
  observer: {c1: 22.0, c2: 125.0, c3: 25.0, c4: 1700.0, c5: 1000.0}
  kinematic: {k1: 2.0, k2: 4.0, k3: 4.0, A: 2.0, B: 1.0, smc_eta_v: 0.5, smc_eta_omega: 0.5}
  dynamic: {k4: 5.0, k5: 5.0}

variant:
  estimator: proposed
  controller: shunting
  observer: eso
  comm_noise_std: 0.0
  consensus: normalised   # 'paper': eq 3 as printed (the sum over neighbours)
