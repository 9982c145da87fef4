# The neighbour match (beyond the paper, ModelConfig.neighbour_match): I and alpha also see how far each
# sender is from the neighbour the receiver observes, so a silent observed neighbour (non-cooperative, or
# its message lost) is told apart from a talking one. An A/B against stage8_match_control.yaml (the same
# data, steps and seed, without the match): from the shipped network (pose 7) with the match's 2 input
# columns at zero (python -m commgen_swarm.training.pose_init runs/pose7/final
# runs/match-init/final --match), 3000 steps on the 4-agent demonstrations and a DAgger round that the
# shipped network alone drove (SA-CADRL labelled; seeds 1701-1704): 4 agents with non-cooperative agents
# in 80% of episodes (300), 8 agents (300), 16 agents (200), 4 agents with 95% of steps silent (150).
#   commgen-swarm train training/configs/stage8_match.yaml
data: [data/cadrl_4agents_margin010, data/dagger_p7_n4nc, data/dagger_p7_n8, data/dagger_p7_n16, data/dagger_p7_n4drop]
data_weights: [0.3, 0.3, 0.15, 0.15, 0.1]
init_checkpoint: runs/match-init/final
output_dir: runs/match
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true,
  neighbour_match: true, field_hidden: 256, field_layers: 2}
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
