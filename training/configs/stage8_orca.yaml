# Stage 8, ORCA-labelled variant (an A/B of the relabelling expert; beyond the paper: DAgger beyond 4 agents, second round): fine-tune the stage-7 weights
# (runs/m1-dagger6n/final, shipped as checkpoints/commgen-default until this stage) on the 4-agent
# demonstrations, the stage-7 DAgger sets, and a new round relabelled while the stage-7 network
# alone (message hold 20) drove: 4 agents with non-cooperative agents in 80% of episodes, 8 agents,
# 16 agents, and 4 agents with 95% of timesteps silent (training/recipe_default.sh, stage 8).
# The new round's 4-agent non-cooperative, 8- and 16-agent states are the same as stage 8's (same
# learner, seeds and noise); ORCA labels them instead of SA-CADRL (training/dagger.py --expert orca).
#   commgen-swarm train training/configs/stage8_orca.yaml
data: [data/cadrl_4agents_margin010, data/dagger_n4_a, data/dagger_n4_drop, data/dagger_n8_a, data/dagger_n16_a,
       data/dagger_r8o_n4nc, data/dagger_r8o_n8, data/dagger_r8o_n16, data/dagger_r8_n4drop]
data_weights: [0.25, 0.1, 0.05, 0.1, 0.1, 0.12, 0.12, 0.1, 0.06]
init_checkpoint: runs/m1-dagger6n/final
output_dir: runs/m1-dagger7o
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
seed: 8
device: cpu
num_threads: 2
