# hapticlab protocol file: the paper's experiment, the static task then the three dynamic blocks.
#
# Schema: docs/protocols.md. Positions in m in the shoulder frame (origin at
# the shoulder joint, x2 forward), times in s, forces in N, angles in degrees.
# Every value is the paper's (Boerner, Endo & Hirche 2020, sections 2.3.2,
# 2.4.1, 2.4.2) unless marked "our choice".

protocol: experiment
description: "The paper's experiment: the static postural task, then 3 dynamic blocks."
seed: null                # null: the runner draws a seed from OS entropy and stores it
tasks: [static, dynamic]  # the tasks, in the order they run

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

dynamic:                  # dynamic reaching task (paper 2.3.2, 2.4.1, 2.4.2)
  start: [0.0, 0.30]      # start of the reach [x1, x2], m, shoulder frame
  goal: [0.0, 0.55]       # goal of the reach, m, shoulder frame
  trigger_x2: 0.40        # perturbation onset when the hand reaches x2 = 0.40 m
  perturbation:           # force perturbation, eq 29
    amplitude: 40.0       # first peak A_pert, N
    T_p1: 0.070           # part-1 duration, s (T_pert = 175 ms)
  blocks: 3               # consecutive blocks (against fatigue, 2.4.1)
  trials_per_block: 60    # reaches per block
  perturbed_per_block: 20 # randomly placed perturbed reaches per block (33 %)
  # perturbation angles, degrees (as in the static task); each 3 times in all
  angles_deg: [15, 30, 45, 60, 75, 105, 120, 135, 150, 165,
               195, 210, 225, 240, 255, 285, 300, 315, 330, 345]
  wait_at_start: [0.5, 1.5]   # s, uniform random wait at the start before the go cue
                              # (admittance on; not in the paper: our choice against anticipation)
  movement_duration: 2.0  # instructed movement duration, s (2.4.2)
  beep_at: 2.0            # beep this long after the go cue, s (2.4.2)
  max_duration: 4.0       # s from the go cue to the goal; slower: aborted "too slow" (our choice)
  goal_radius: 0.01       # m, the hand is at the goal within this distance (our choice)
  goal_hold: 0.2          # s inside goal_radius = goal reached (our choice)
  start_tolerance: 0.01   # m; farther from the start before the go cue aborts (our choice)
  record_after_goal: 0.5  # s recorded after the goal, admittance still on (our choice)
  hide_cursor_during_perturbation: true   # paper 2.4.1
  pause_between_blocks: true              # the operator confirms each block (our choice)
