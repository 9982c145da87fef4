# As distill_clear3_shield_heard16.yaml (the shipped network's recipe), with the filter random_8_noncoop_2.yaml
# ships instead of the default one: it keeps clear of the senders heard and gives an observed neighbour no
# message places 1.5 s and 0.4 m (shielded_plans(..., heard=) gives it who heard whom in the training scene).
# Tried 2026-12-25, not shipped (docs/POLICY.md).
#   commgen-swarm train training/configs/distill_clear3_shield_silent.yaml
data: [data/cadrl_4agents_margin010, data/dagger_c3_n4nc, data/dagger_c3_n8, data/dagger_c3_n16, data/dagger_c3_n4drop]
data_weights: [0.3, 0.3, 0.15, 0.15, 0.1]
init_checkpoint: checkpoints/commgen-clear3  # clear 3, the teacher (frozen) and the student's start
output_dir: runs/distill-shield-silent
model: {horizon: 8, message_dim: 32, comm_dim: 64, comm_hidden: 128, pair_geometry: true, message_pose: true,
  field_hidden: 256, field_layers: 2}
inference: {euler_steps: 1, guidance_weight: 1.0, noise_scale: 0.5, refine_without_messages: true, message_hold: 20}
distill_guidance: 2.0
distill_shield: {messages: senders, silent_horizon_s: 1.5, silent_margin: 0.4}  # the filter random_8_noncoop_2.yaml ships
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
