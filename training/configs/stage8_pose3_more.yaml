# Control for stage8_relay.yaml: pose 3 fine-tuned another 3000 steps on the same data without the
# relay, so that the relay's effect is not read into more training.
#   commgen-swarm train training/configs/stage8_pose3_more.yaml
data: [data/cadrl_4agents_margin010, data/dagger_n4_a, data/dagger_n4_drop, data/dagger_n8_a, data/dagger_n16_a,
       data/dagger_r8_n4nc, data/dagger_r8_n8, data/dagger_r8_n16, data/dagger_r8_n4drop,
       data/dagger_p1_n4nc, data/dagger_p1_n8, data/dagger_p1_n16, data/dagger_p1_n4drop,
       data/dagger_p2_n4nc, data/dagger_p2_n8, data/dagger_p2_n16, data/dagger_p2_n4drop]
data_weights: [0.18, 0.04, 0.03, 0.05, 0.05, 0.06, 0.06, 0.06, 0.03, 0.07, 0.07, 0.07, 0.03, 0.07, 0.06, 0.05, 0.02]
init_checkpoint: runs/pose3/final
output_dir: runs/pose3-more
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
