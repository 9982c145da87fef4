# Guidance distillation of the shipped network (beyond the paper): the field learns to give in one
# evaluation the decision clear 3 takes with w = 2 in two; the communication module stays clear 3's.
# Run at guidance weight 1 (one field row per agent instead of two).
#   commgen-swarm train training/configs/distill_clear3.yaml
data: [data/cadrl_4agents_margin010, data/dagger_c1_n4nc, data/dagger_c1_n8, data/dagger_c1_n16, data/dagger_c1_n4drop]
data_weights: [0.3, 0.3, 0.15, 0.15, 0.1]
init_checkpoint: checkpoints/commgen-clear3  # clear 3, the teacher (frozen) and the student's start
output_dir: runs/distill-clear3-6k
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true,
  field_hidden: 256, field_layers: 2}
inference: {euler_steps: 1, guidance_weight: 1.0, noise_scale: 0.5, refine_without_messages: true, message_hold: 20}
distill_guidance: 2.0
link_dropout: 0.3  # the teacher's decision on partial message sets too (lost or held messages at run time)
lr: 0.0003
batch_scenes: 128
steps: 6000
warmup_steps: 100
eval_every: 0
checkpoint_every: 1000
eval_agent_counts: [4, 8]
eval_episodes: 40
seed: 21
device: cpu
num_threads: 2
ema_decay: 0.999
