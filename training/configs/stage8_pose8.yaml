# Shared-frame pose in messages, eighth step (beyond the paper): runs/pose7/final (stage8_pose7.yaml, shipped)
# fine-tuned 3000 steps, weights averaged (ema_decay 0.999), on stage8_pose7's data (weights x 0.815) plus a
# sixth DAgger round relabelled by SA-CADRL while pose7 alone drove (noise 0.5, held messages; seeds
# 1601-1603, 1605): 4 agents with non-cooperative agents in 80% of episodes (300), 8 agents (300), 16 agents (300),
# 8 agents with 95% of steps silent (150).
#   commgen-swarm train training/configs/stage8_pose8.yaml
data: [data/cadrl_4agents_margin010, data/dagger_n4_a, data/dagger_n4_drop, data/dagger_n8_a,
  data/dagger_n16_a, data/dagger_r8_n4nc, data/dagger_r8_n8, data/dagger_r8_n16,
  data/dagger_r8_n4drop, data/dagger_p1_n4nc, data/dagger_p1_n8, data/dagger_p1_n16,
  data/dagger_p1_n4drop, data/dagger_p2_n4nc, data/dagger_p2_n8, data/dagger_p2_n16,
  data/dagger_p2_n4drop, data/dagger_p3_n4nc, data/dagger_p3_n8, data/dagger_p3_n16,
  data/dagger_p3_n4drop, data/dagger_p4_n4nc, data/dagger_p4_n8, data/dagger_p4_n16,
  data/dagger_p4_n4drop, data/dagger_p5_n4nc, data/dagger_p5_n8, data/dagger_p5_n16,
  data/dagger_p5_n4drop, data/dagger_p5_n8drop, data/dagger_p6_n4nc, data/dagger_p6_n8,
  data/dagger_p6_n16, data/dagger_p6_n8drop]
data_weights: [0.0752, 0.0167, 0.0126, 0.0209, 0.0209, 0.025, 0.025, 0.025, 0.0126, 0.0292, 0.0292, 0.0292,
  0.0126, 0.0292, 0.025, 0.0209, 0.0083, 0.0313, 0.0261, 0.0365, 0.0104, 0.0391, 0.0391, 0.0391,
  0.013, 0.0408, 0.0408, 0.0489, 0.0163, 0.0163, 0.045, 0.05, 0.07, 0.02]
init_checkpoint: runs/pose7/final
output_dir: runs/pose8
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true, field_hidden: 256,
  field_layers: 2}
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
seed: 13
device: cpu
num_threads: 2
ema_decay: 0.999
