# Relayed neighbours (beyond the paper: ModelConfig.relay_neighbours): pose 3's weights (the shipped
# commgen-default) with the relay's 5 new pair-feature columns at zero, fine-tuned 3000 steps on pose
# 3's data. I and alpha then also see where each sender's nearest neighbour is (non-cooperative
# agents included, who send nothing).
#   python -m commgen_swarm.training.pose_init runs/pose3/final runs/relay-init/final --relay
#   commgen-swarm train training/configs/stage8_relay.yaml
data: [data/cadrl_4agents_margin010, data/dagger_n4_a, data/dagger_n4_drop, data/dagger_n8_a, data/dagger_n16_a,
       data/dagger_r8_n4nc, data/dagger_r8_n8, data/dagger_r8_n16, data/dagger_r8_n4drop,
       data/dagger_p1_n4nc, data/dagger_p1_n8, data/dagger_p1_n16, data/dagger_p1_n4drop,
       data/dagger_p2_n4nc, data/dagger_p2_n8, data/dagger_p2_n16, data/dagger_p2_n4drop]
data_weights: [0.18, 0.04, 0.03, 0.05, 0.05, 0.06, 0.06, 0.06, 0.03, 0.07, 0.07, 0.07, 0.03, 0.07, 0.06, 0.05, 0.02]
init_checkpoint: runs/relay-init/final
output_dir: runs/relay1
model:
  horizon: 8
  message_dim: 32
  comm_dim: 64
  comm_hidden: 128
  pair_geometry: true
  message_pose: true
  relay_neighbours: true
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
