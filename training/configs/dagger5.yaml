# Stage 6: a fifth DAgger round on top of stage 5 (dagger4.yaml), 4-agent cases only:
#   python -m commgen_swarm.training.dagger --checkpoint runs/m1-dagger4/final --episodes 300 --batch 50 --seed 92 \
#       --euler-steps 1 --guidance 2.0 --max-steps 120 --expert-radius-margin 0.1 --out data/dagger_m8
#   python -m commgen_swarm.training.dagger --checkpoint runs/m1-dagger4/final --episodes 400 --batch 50 --seed 91 \
#       --euler-steps 1 --guidance 2.0 --max-steps 120 --expert-radius-margin 0.1 \
#       --noncooperative-fraction 0.8 --out data/dagger_m9
#   commgen-swarm train training/configs/dagger5.yaml
data: [data/cadrl_4agents_margin010, data/dagger_m1, data/dagger_m2, data/dagger_m3, data/dagger_m4, data/dagger_m5,
       data/dagger_m6, data/dagger_m7, data/dagger_m8, data/dagger_m9]
data_weights: [0.35, 0.06, 0.06, 0.06, 0.07, 0.07, 0.08, 0.08, 0.08, 0.09]
init_checkpoint: runs/m1-dagger4/final
output_dir: runs/m1-dagger5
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
  refine_without_messages: false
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
seed: 5
device: cpu
num_threads: 2
