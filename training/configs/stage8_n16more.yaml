# More weight on dense scenes (issue 13: N=16 is the cell furthest from its target): the control
# (stage8_match_control.yaml) plus a second 16-agent DAgger round the shipped network drove
# (data/dagger_p7_n16b and _n16c: 150 episodes each, non-cooperative agents in 30%, seeds 1705 and 1706), 16-agent scenes
# 0.25 of every batch instead of 0.15.
#   python -m commgen_swarm.training.dagger --checkpoint checkpoints/commgen-default --seed 1705 --episodes 150 \
#     --noncooperative-fraction 0.3 --batch 50 --agents 16 --dropout 0.0 --max-steps 120 \
#     --expert-radius-margin 0.1 --out data/dagger_p7_n16b   (and --seed 1706 --out data/dagger_p7_n16c)
#   commgen-swarm train training/configs/stage8_n16more.yaml
data: [data/cadrl_4agents_margin010, data/dagger_p7_n4nc, data/dagger_p7_n8, data/dagger_p7_n16, data/dagger_p7_n16b, data/dagger_p7_n16c,
  data/dagger_p7_n4drop]
data_weights: [0.25, 0.25, 0.15, 0.1, 0.075, 0.075, 0.1]
init_checkpoint: runs/pose7/final
output_dir: runs/n16more
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true,
  field_hidden: 256, field_layers: 2}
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
