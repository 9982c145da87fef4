# Stage 3 of the default checkpoint: a second DAgger round on top of stage 2 (dagger.yaml):
#   python -m commgen_swarm.training.dagger --checkpoint runs/m1-dagger/final --episodes 240 --batch 40 --seed 98 \
#       --euler-steps 1 --guidance 2.0 --max-steps 120 --expert-radius-margin 0.1 --out data/dagger_m2
#   python -m commgen_swarm.training.dagger --checkpoint runs/m1-dagger/final --episodes 200 --batch 40 --seed 97 \
#       --euler-steps 1 --guidance 2.0 --max-steps 120 --expert-radius-margin 0.1 \
#       --noncooperative-fraction 0.6 --out data/dagger_m3
#   commgen-swarm train training/configs/dagger2.yaml
data: [data/cadrl_4agents_margin010, data/dagger_m1, data/dagger_m2, data/dagger_m3]
data_weights: [0.55, 0.15, 0.15, 0.15]
init_checkpoint: runs/m1-dagger/final
output_dir: runs/m1-dagger2
model:
  horizon: 8
  message_dim: 32
  comm_dim: 64
  comm_hidden: 128
  pair_geometry: true
  field_hidden: 256
  field_layers: 2
inference:
  euler_steps: 1
  guidance_weight: 2.0
  refine_without_messages: true
lambda_1: 0.5
lambda_2: 0.5
lr: 3.0e-4
batch_scenes: 128
steps: 4000
warmup_steps: 100
eval_every: 2000
checkpoint_every: 1000
eval_agent_counts: [4, 6, 8]
eval_episodes: 40
seed: 2
device: cpu
num_threads: 2
