# The paper's method to the letter, in the paper's own action space (issue 13): as paper.yaml, but
# the flow lives in the commands themselves, [speed m/s, heading change rad/step] (Sec. II-C:
# a_i = [v_i, dtheta_i], A in R^{K x 2}), neither rescaled nor standardised (model.action_space: raw).
# paper.yaml keeps this project's plan space [speed / v_pref, heading from the goal], standardised.
#   commgen-swarm train training/configs/paper_raw.yaml
data: data/cadrl_4agents_margin010
output_dir: runs/paper_raw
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
steps: 20000
warmup_steps: 300
eval_every: 2000
checkpoint_every: 2000
eval_agent_counts: [4, 6, 8]
eval_episodes: 40
seed: 0
device: cpu
num_threads: 2
