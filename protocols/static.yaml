# hapticlab protocol file: the static postural task of the paper.
#
# Schema: docs/protocols.md. Positions in m in the shoulder frame (origin at
# the shoulder joint, x2 forward), times in s, forces in N, angles in degrees.
# Every value is the paper's (Boerner, Endo & Hirche 2020, sections 2.3.2,
# 2.4.1, 2.4.2) unless marked "our choice".

protocol: static
description: "Static postural task: 5 postures x 20 angles, 8 mm position perturbations."
seed: null                # null: the runner draws a seed from OS entropy and stores it
tasks: [static]  # the tasks, in the order they run

static:                   # static postural task (paper 2.3.2, 2.4.1, 2.4.2)
  postures:               # held hand positions [x1, x2], m, shoulder frame, in this order
    - [0.0, 0.35]         # P1 (the paper's first position, bottom of the workspace)
    - [-0.10, 0.45]       # P2
    - [0.0, 0.55]         # P3
    - [0.10, 0.45]        # P4
    - [0.0, 0.45]         # P5
  # perturbation angles, degrees: 15 k for k = 1..24 without multiples of 90 (20 angles)
  angles_deg: [15, 30, 45, 60, 75, 105, 120, 135, 150, 165,
               195, 210, 225, 240, 255, 285, 300, 315, 330, 345]
  perturbation:           # open-loop position perturbation, eq 27-28
    amplitude: 0.008      # peak displacement, m (8 mm)
    T_p1: 0.160           # part-1 duration, s (T_p2 = 1.5 T_p1, T_pert = 400 ms)
  random_wait: [1.0, 3.0] # uniform wait from the end of settling to the onset, s (T_random, 2.4.1)
  settle: 0.5             # s held at the posture before the random wait starts (our choice)
  record_after: 1.0       # s recorded after the onset, >= T_pert (our choice)
  repeats: 1              # each angle this many times per posture (paper: once, 2.3.2)
