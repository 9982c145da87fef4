# Guidance distillation with the safety filter folded in (beyond the paper): the student imitates clear 3's
# guided decision after the default filter, so the network alone learns the filter's corrections.
#   commgen-swarm train training/configs/distill_clear3_shield.yaml --set num_threads=1
data: [data/cadrl_4agents_margin010, data/dagger_c1_n4nc, data/dagger_c1_n8, data/dagger_c1_n16, data/dagger_c1_n4drop]
data_weights: [0.3, 0.3, 0.15, 0.15, 0.1]
init_checkpoint: checkpoints/commgen-clear3  # clear 3, the teacher (frozen) and the student's start
output_dir: runs/distill-shield
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true,
  field_hidden: 256, field_layers: 2}
inference: {euler_steps: 1, guidance_weight: 1.0, noise_scale: 0.5, refine_without_messages: true, message_hold: 20}
distill_guidance: 2.0
distill_shield: {}  # the default filter (1 s look-ahead against the observed neighbour)
distill_shield_weight: 4.0  # its corrections are a few percent of the rows
link_dropout: 0.3  # the teacher's decision on partial message sets too (lost or held messages at run time)
lr: 0.0003
batch_scenes: 128
steps: 6000
warmup_steps: 100
eval_every: 0
checkpoint_every: 1000
eval_agent_counts: [4, 8]
eval_episodes: 40
seed: 23
device: cpu
num_threads: 2
ema_decay: 0.999
