# The shipped checkpoint, stage 7 (beyond the paper: DAgger beyond 4 agents): fine-tune the stage-6
# weights on the 4-agent demonstrations plus DAgger relabelling of the network alone (no filter)
# driving 4 agents, 4 agents with 60% of timesteps silent, 8 and 16 agents
# (training/recipe_default.sh, stage 7; the relabel commands are there):
#   commgen-swarm train training/configs/multi_n.yaml
data: [data/cadrl_4agents_margin010, data/dagger_n4_a, data/dagger_n4_drop, data/dagger_n8_a, data/dagger_n16_a]
data_weights: [0.3, 0.25, 0.1, 0.2, 0.15]
init_checkpoint: runs/m1-dagger5/final
output_dir: runs/m1-dagger6n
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
link_dropout: 0.0
lr: 3.0e-4
batch_scenes: 128
steps: 3000
warmup_steps: 100
eval_every: 2000
checkpoint_every: 1000
eval_agent_counts: [4, 8]
eval_episodes: 40
seed: 7
device: cpu
num_threads: 2
