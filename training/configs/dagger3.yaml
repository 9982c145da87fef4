# Stage 4: a third DAgger round on top of stage 3 (dagger2.yaml), 4-agent cases only:
#   python -m commgen_swarm.training.dagger --checkpoint runs/m1-dagger2/final --episodes 300 --batch 50 --seed 96 \
#       --euler-steps 1 --guidance 2.0 --max-steps 120 --expert-radius-margin 0.1 --out data/dagger_m4
#   python -m commgen_swarm.training.dagger --checkpoint runs/m1-dagger2/final --episodes 300 --batch 50 --seed 95 \
#       --euler-steps 1 --guidance 2.0 --max-steps 120 --expert-radius-margin 0.1 \
#       --noncooperative-fraction 0.7 --out data/dagger_m5
#   commgen-swarm train training/configs/dagger3.yaml
data: [data/cadrl_4agents_margin010, data/dagger_m1, data/dagger_m2, data/dagger_m3, data/dagger_m4, data/dagger_m5]
data_weights: [0.45, 0.1, 0.1, 0.1, 0.125, 0.125]
init_checkpoint: runs/m1-dagger2/final
output_dir: runs/m1-dagger3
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
seed: 3
device: cpu
num_threads: 2
