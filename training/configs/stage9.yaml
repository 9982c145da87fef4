# Stage 9 (beyond the paper: DAgger beyond 4 agents, third round): fine-tune the stage-8 weights
# (runs/m1-dagger7/final) on the 4-agent demonstrations, the stage-7 and stage-8 DAgger sets, and
# a round relabelled by SA-CADRL while the stage-8 network alone drove: 4 agents with
# non-cooperative agents in 80% of episodes, 16 agents, and 8 agents (half the episodes with
# non-cooperative agents) (training/recipe_default.sh, stage 9).
#   commgen-swarm train training/configs/stage9.yaml
data: [data/cadrl_4agents_margin010, data/dagger_n4_a, data/dagger_n4_drop, data/dagger_n8_a, data/dagger_n16_a,
       data/dagger_r8_n4nc, data/dagger_r8_n8, data/dagger_r8_n16, data/dagger_r8_n4drop,
       data/dagger_r9_n4nc, data/dagger_r9_n16, data/dagger_r9_n8]
data_weights: [0.22, 0.06, 0.04, 0.06, 0.06, 0.07, 0.07, 0.07, 0.06, 0.1, 0.1, 0.09]
init_checkpoint: runs/m1-dagger7/final
output_dir: runs/m1-dagger8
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
seed: 9
device: cpu
num_threads: 2
