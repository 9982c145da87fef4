# Shared-frame pose in messages, second step (beyond the paper): runs/pose1/final (stage8_pose.yaml)
# fine-tuned 3000 steps on stage 8's data plus a DAgger round relabelled by SA-CADRL while pose1
# alone drove (noise 0.5, held messages; seeds 1101-1104): 4 agents with non-cooperative agents in
# 80% of episodes (300), 16 agents (120), 8 agents (200), 4 agents with 95% of steps silent (200).
#   commgen-swarm train training/configs/stage8_pose2.yaml
data: [data/cadrl_4agents_margin010, data/dagger_n4_a, data/dagger_n4_drop, data/dagger_n8_a, data/dagger_n16_a,
       data/dagger_r8_n4nc, data/dagger_r8_n8, data/dagger_r8_n16, data/dagger_r8_n4drop,
       data/dagger_p1_n4nc, data/dagger_p1_n8, data/dagger_p1_n16, data/dagger_p1_n4drop]
data_weights: [0.2, 0.05, 0.04, 0.06, 0.06, 0.08, 0.08, 0.07, 0.04, 0.1, 0.1, 0.08, 0.04]
init_checkpoint: runs/pose1/final
output_dir: runs/pose2
model:
  horizon: 8
  message_dim: 32
  comm_dim: 64
  comm_hidden: 128
  pair_geometry: true
  message_pose: true
  field_hidden: 256
  field_layers: 2
inference:
  euler_steps: 1
  guidance_weight: 2.0
  refine_without_messages: true
  message_hold: 20
lambda_1: 0.5
lambda_2: 0.5
link_dropout: 0.0
lr: 3.0e-4
batch_scenes: 128
steps: 3000
warmup_steps: 100
eval_every: 0
checkpoint_every: 1000
eval_agent_counts: [4, 8]
eval_episodes: 40
seed: 8
device: cpu
num_threads: 2
