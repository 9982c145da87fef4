# Beyond the paper, on 4-agent data only: the paper-plan network (checkpoints/commgen-paper-plan: plan space,
# no pair features, no pose, no DAgger) fine-tuned 3,000 steps on the same 4-agent demonstrations with the
# plan-clearance losses of clear 3 (weight 20, silent 6), run at S = 1, w = 2. A Table I row for what the
# losses buy without any data beyond the paper's.
#   commgen-swarm train training/configs/paper_plan_clearance.yaml
data: data/cadrl_4agents_margin010
init_checkpoint: checkpoints/commgen-paper-plan
output_dir: runs/paper-plan-clearance
model:
  horizon: 8
  action_space: plan
  message_dim: 32
  comm_dim: 64
  comm_hidden: 128
  pair_geometry: false
  field_hidden: 256
  field_layers: 2
inference: {euler_steps: 1, guidance_weight: 2.0, noise_scale: 1.0, refine_without_messages: true}
lambda_1: 0.5
lambda_2: 0.5
clearance_weight: 20.0
clearance_silent_weight: 6.0
clearance_margin: 0.05
lr: 0.0003
batch_scenes: 128
steps: 3000
warmup_steps: 100
eval_every: 0
checkpoint_every: 1000
eval_agent_counts: [4, 8]
eval_episodes: 40
seed: 14
device: cpu
num_threads: 2
ema_decay: 0.999
