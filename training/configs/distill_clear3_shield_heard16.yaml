# The shipped network (checkpoints/commgen-default since 2026-12-25): as distill_clear3_shield_heard.yaml (the
# default filter, which tests the observed neighbour 1 s ahead with 5 cm to spare, on the rows that heard a
# message; w = 0 stays the teacher's) on clear 3's own DAgger round (data/dagger_c3_*, recipe_default.sh), the
# filtered rows weighted 16.
#   commgen-swarm train training/configs/distill_clear3_shield_heard16.yaml
data: [data/cadrl_4agents_margin010, data/dagger_c3_n4nc, data/dagger_c3_n8, data/dagger_c3_n16, data/dagger_c3_n4drop]
data_weights: [0.3, 0.3, 0.15, 0.15, 0.1]
init_checkpoint: checkpoints/commgen-clear3  # clear 3, the teacher (frozen) and the student's start
output_dir: runs/distill-shield-heard16
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true,
  field_hidden: 256, field_layers: 2}
inference: {euler_steps: 1, guidance_weight: 1.0, noise_scale: 0.5, refine_without_messages: true, message_hold: 20}
distill_guidance: 2.0
distill_shield: {}  # the default filter (1 s look-ahead against the observed neighbour)
distill_shield_weight: 16.0  # its corrections are 2% of the rows (4: less, docs/POLICY.md)
distill_shield_silent: false  # only the rows that heard a message are filtered; w = 0 stays the teacher's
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
