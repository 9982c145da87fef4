# clear 3 fine-tuned 1,000 steps with the plan-clearance penalty against non-cooperative partners x 3.0, margin 0.2 (m), and the arrived senders left out in training and at run time (as stage8_clear4_ia_1k.yaml)
#   commgen-swarm train training/configs/stage8_clear4_nc3m_ia.yaml
data: [data/cadrl_4agents_margin010, data/dagger_c1_n4nc, data/dagger_c1_n8, data/dagger_c1_n16, data/dagger_c1_n4drop]
data_weights: [0.3, 0.3, 0.15, 0.15, 0.1]
init_checkpoint: checkpoints/commgen-clear3  # clear 3 (the weights of runs/clear3-silent6/final, training/recipe_default.sh)
output_dir: runs/clear4-nc3m-ia
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true,
  field_hidden: 256, field_layers: 2}
inference: {euler_steps: 1, guidance_weight: 2.0, noise_scale: 0.5, refine_without_messages: true, message_hold: 20,
  ignore_arrived: 0.2}
ignore_arrived: 0.2
lambda_1: 0.5
lambda_2: 0.5
link_dropout: 0.0
clearance_weight: 20.0
clearance_silent_weight: 6.0
clearance_margin: 0.05
clearance_noncoop_weight: 3.0
clearance_noncoop_margin: 0.2
lr: 0.0003
batch_scenes: 128
steps: 1000
warmup_steps: 100
eval_every: 0
checkpoint_every: 1000
eval_agent_counts: [4, 8]
eval_episodes: 40
seed: 15
device: cpu
num_threads: 2
ema_decay: 0.999
