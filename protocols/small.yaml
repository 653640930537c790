protocol: small   # 8 trials to try a rig or a session quickly (schema: docs/protocols.md)
seed: 11
tasks: [static, dynamic]
static:
  postures: [[0.0, 0.45]]
  angles_deg: [15, 105]
dynamic:
  blocks: 2
  trials_per_block: 3
  perturbed_per_block: 1
  angles_deg: [15, 105]
