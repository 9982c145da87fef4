# Ablation of the pair features (issue 13, item 5): paper_plan.yaml with model.pair_geometry on (a message
# is [M(o_i), o_i] and I, alpha see 13 frame-invariant features of the pair; communication.pair_geometry),
# everything else equal (data, steps, seed, plan space, S = 5 with the warm start, w = 1).
#   commgen-swarm train training/configs/paper_plan_pairs.yaml
data: data/cadrl_4agents_margin010
output_dir: runs/paper_plan_pairs
model:
  horizon: 8
  action_space: plan
  message_dim: 32
  comm_dim: 64
  comm_hidden: 128
  pair_geometry: true
  field_hidden: 256
  field_layers: 2
inference:
  euler_steps: 5
  guidance_weight: 1.0
  refine_without_messages: true
lambda_1: 0.5
lambda_2: 0.5
lr: 1.0e-3
batch_scenes: 128
steps: 20000
warmup_steps: 300
eval_every: 2000
checkpoint_every: 2000
eval_agent_counts: [4, 6, 8]
eval_episodes: 40
seed: 0
device: cpu
num_threads: 2
