# Capacity (issue 13: "a larger or different network"): the shipped network (pose 7) grown by
# twice the hidden units in M, I and alpha (256, the new ones silent at the start) with
#   python -m commgen_swarm.training.grow runs/pose7/final runs/grow-comm-init/final --comm-hidden 256
# and fine-tuned as its control, stage8_match_control.yaml (the same data, steps and seed).
#   commgen-swarm train training/configs/stage8_grow_comm.yaml
data: [data/cadrl_4agents_margin010, data/dagger_p7_n4nc, data/dagger_p7_n8, data/dagger_p7_n16, data/dagger_p7_n4drop]
data_weights: [0.3, 0.3, 0.15, 0.15, 0.1]
init_checkpoint: runs/grow-comm-init/final
output_dir: runs/grow-comm
model: {horizon: 8, message_dim: 32, comm_dim: 64, pair_geometry: true, message_pose: true,
  field_hidden: 256, field_layers: 2, comm_hidden: 256}
inference: {euler_steps: 1, guidance_weight: 2.0, refine_without_messages: true, message_hold: 20}
lambda_1: 0.5
lambda_2: 0.5
link_dropout: 0.0
lr: 0.0003
batch_scenes: 128
steps: 3000
warmup_steps: 100
eval_every: 0
checkpoint_every: 1000
eval_agent_counts: [4, 8]
eval_episodes: 40
seed: 12
device: cpu
num_threads: 2
ema_decay: 0.999
