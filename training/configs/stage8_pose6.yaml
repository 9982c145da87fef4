# Shared-frame pose in messages, sixth step (beyond the paper): a longer fine-tune with no new data --
# runs/pose5/final trained 8000 more steps (peak lr 2e-4, cosine, weights averaged with ema_decay 0.999)
# on stage8_pose5's data, to see whether the aggregate DAgger data holds more than 3000-step fine-tunes took.
#   commgen-swarm train training/configs/stage8_pose6.yaml
data: [data/cadrl_4agents_margin010, data/dagger_n4_a, data/dagger_n4_drop, data/dagger_n8_a, data/dagger_n16_a,
  data/dagger_r8_n4nc, data/dagger_r8_n8, data/dagger_r8_n16, data/dagger_r8_n4drop, data/dagger_p1_n4nc, data/dagger_p1_n8,
  data/dagger_p1_n16, data/dagger_p1_n4drop, data/dagger_p2_n4nc, data/dagger_p2_n8, data/dagger_p2_n16, data/dagger_p2_n4drop,
  data/dagger_p3_n4nc, data/dagger_p3_n8, data/dagger_p3_n16, data/dagger_p3_n4drop, data/dagger_p4_n4nc, data/dagger_p4_n8,
  data/dagger_p4_n16, data/dagger_p4_n4drop]
data_weights: [0.1152, 0.0256, 0.0192, 0.032, 0.032, 0.0384, 0.0384, 0.0384, 0.0192, 0.0448, 0.0448, 0.0448, 0.0192,
  0.0448, 0.0384, 0.032, 0.0128, 0.048, 0.04, 0.056, 0.016, 0.06, 0.06, 0.06, 0.02]
init_checkpoint: runs/pose5/final
output_dir: runs/pose6
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true, field_hidden: 256,
  field_layers: 2}
inference: {euler_steps: 1, guidance_weight: 2.0, refine_without_messages: true, message_hold: 20}
lambda_1: 0.5
lambda_2: 0.5
link_dropout: 0.0
lr: 0.0002
batch_scenes: 128
steps: 8000
warmup_steps: 200
eval_every: 0
checkpoint_every: 2000
eval_agent_counts: [4, 8]
eval_episodes: 40
seed: 11
device: cpu
num_threads: 2
ema_decay: 0.999
