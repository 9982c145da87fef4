# clear 3 with the clearance loss also on the decision each agent would take hearing nothing
# (clearance_silent_weight 3: the unconditioned field's, from the same noise): keeps the no-message behaviour safe.
#   commgen-swarm train training/configs/stage8_clear3_silent3.yaml
data: [data/cadrl_4agents_margin010, data/dagger_c1_n4nc, data/dagger_c1_n8, data/dagger_c1_n16, data/dagger_c1_n4drop]
data_weights: [0.3, 0.3, 0.15, 0.15, 0.1]
init_checkpoint: runs/clearance/final  # clear 1 (training/recipe_default.sh; the weights of checkpoints/commgen-default at 568d9cb)
output_dir: runs/clear3-silent3
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true,
  field_hidden: 256, field_layers: 2}
inference: {euler_steps: 1, guidance_weight: 2.0, noise_scale: 0.5, refine_without_messages: true, message_hold: 20}
lambda_1: 0.5
lambda_2: 0.5
link_dropout: 0.0
clearance_weight: 20.0
clearance_silent_weight: 3.0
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
