# Stage 2 of the default checkpoint: fine-tune stage 1 (default.yaml) on the demonstrations plus
# DAgger relabels of the states the stage-1 policy visits (training/dagger.py):
#   commgen-swarm train training/configs/default.yaml --set output_dir=runs/m1
#   python -m commgen_swarm.training.dagger --checkpoint runs/m1/final --episodes 240 --batch 40 --seed 99 \
#       --euler-steps 1 --guidance 2.0 --max-steps 120 --expert-radius-margin 0.1 --out data/dagger_m1
#   commgen-swarm train training/configs/dagger.yaml
data: [data/cadrl_4agents_margin010, data/dagger_m1]
data_weights: [0.7, 0.3]
init_checkpoint: runs/m1/final
output_dir: runs/m1-dagger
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
lr: 5.0e-4
batch_scenes: 128
steps: 4000
warmup_steps: 100
eval_every: 2000
checkpoint_every: 1000
eval_agent_counts: [4, 6, 8]
eval_episodes: 40
seed: 1
device: cpu
num_threads: 2
