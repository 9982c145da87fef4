# The paper's method to the letter in its own action space (paper.yaml) with twice the budget:
# 4,000 four-agent demonstrations instead of 2,000 (the second 2,000 with 1-2 non-cooperative agents in
# 75% of episodes instead of 25%: the paper does not say how its demonstrations mix them) and 40,000
# steps instead of 20,000. Still 4 agents only, the paper's losses, S = 5 with the warm start, no DAgger.
#   commgen-swarm collect --episodes 2000 --seed 1 --noncooperative-fraction 0.75 --expert-radius-margin 0.1 \
#     --out data/cadrl_4agents_margin010_nc75
#   commgen-swarm train training/configs/paper_2x.yaml
data: [data/cadrl_4agents_margin010, data/cadrl_4agents_margin010_nc75]
output_dir: runs/paper_2x
model:
  horizon: 8
  action_space: raw
  message_dim: 32
  comm_dim: 64
  comm_hidden: 128
  pair_geometry: false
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
steps: 40000
warmup_steps: 300
eval_every: 4000
checkpoint_every: 4000
eval_agent_counts: [4, 6, 8]
eval_episodes: 40
seed: 0
device: cpu
num_threads: 2
