# paper_plan.yaml with the plan-clearance loss (TrainConfig.clearance_weight, beyond the paper), a lever
# measured on 4-agent demonstrations only: the same data, network, steps and seed, and the inference the
# loss shapes (S = 1, guidance w = 2; paper_plan's own best setting, docs/POLICY.md).
#   commgen-swarm train training/configs/paper_plan_clearance.yaml
data: data/cadrl_4agents_margin010
output_dir: runs/paper_plan_clearance
model:
  horizon: 8
  action_space: plan
  message_dim: 32
  comm_dim: 64
  comm_hidden: 128
  pair_geometry: false
  field_hidden: 256
  field_layers: 2
inference:
  euler_steps: 1
  guidance_weight: 2.0
  refine_without_messages: true
lambda_1: 0.5
lambda_2: 0.5
clearance_weight: 20.0
clearance_margin: 0.05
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
