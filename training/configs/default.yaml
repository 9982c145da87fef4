# Default checkpoint: trained on 4-agent SA-CADRL demonstrations, evaluated on 4/6/8 agents.
#   commgen-swarm train training/configs/default.yaml
data: data/cadrl_4agents_margin010
output_dir: runs/commgen-default
model:
  horizon: 8
  message_dim: 32
  comm_dim: 64
  comm_hidden: 128
  pair_geometry: true
  field_hidden: 256
  field_layers: 2
inference:
  euler_steps: 1
  guidance_weight: 2.0
  refine_without_messages: true
lambda_1: 0.5
lambda_2: 0.5
lr: 1.0e-3
batch_scenes: 128
steps: 8000
warmup_steps: 300
eval_every: 2000
checkpoint_every: 2000
eval_agent_counts: [4, 6, 8]
eval_episodes: 40
seed: 0
device: cpu
num_threads: 2
