# hapticlab protocol file: the dynamic reaching task of the paper.
#
# Schema: docs/protocols.md. Positions in m in the shoulder frame (origin at
# the shoulder joint, x2 forward), times in s, forces in N, angles in degrees.
# Every value is the paper's (Boerner, Endo & Hirche 2020, sections 2.3.2,
# 2.4.1, 2.4.2) unless marked "our choice".

protocol: dynamic
description: "Dynamic reaching task: 3 blocks of 60 reaches, 20 perturbed (40 N) per block."
seed: null                # null: the runner draws a seed from OS entropy and stores it
tasks: [dynamic]  # the tasks, in the order they run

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
