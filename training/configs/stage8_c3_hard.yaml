# clear 3, 1,000 steps on a fresh round it drove (seeds 2601-2604) plus the scenes before its learners' failures
# in that round's and a second 4-agent round's non-cooperative episodes (seed 2605, 600 episodes), as 0.15 of a batch
# (training/hard_scenes.py: hard-example emphasis, beyond the paper); the rest as stage8_c3_control.yaml
#   python -m commgen_swarm.training.hard_scenes data/dagger_c3_n4nc data/dagger_c3_n4nc_more --out data/dagger_c3_hard
#   commgen-swarm train training/configs/stage8_c3_hard.yaml
data: [data/cadrl_4agents_margin010, data/dagger_c3_n4nc, data/dagger_c3_n8, data/dagger_c3_n16, data/dagger_c3_n4drop, data/dagger_c3_hard]
data_weights: [0.255, 0.255, 0.1275, 0.1275, 0.085, 0.15]
init_checkpoint: checkpoints/commgen-clear3  # clear 3 (the weights of runs/clear3-silent6/final, training/recipe_default.sh)
output_dir: runs/c3-hard
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true,
  field_hidden: 256, field_layers: 2}
inference: {euler_steps: 1, guidance_weight: 2.0, noise_scale: 0.5, refine_without_messages: true, message_hold: 20}
lambda_1: 0.5
lambda_2: 0.5
link_dropout: 0.0
clearance_weight: 20.0
clearance_silent_weight: 6.0
clearance_margin: 0.05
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
