#!/usr/bin/env bash
# The whole recipe of checkpoints/commgen-default (and, on the way, commgen-local), start to end
# (CPU, about 3.5 h on 2 cores):
#   bash training/recipe_default.sh            # then ship it as its last stage says
# Every step skips what already exists, so a killed run picks up where it stopped (training
# itself resumes from its output_dir/latest). Run nothing else heavy meanwhile: two torch jobs on
# two cores slow each other down many times over (OpenMP threads spin).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
CLI=${CLI:-.venv/bin/commgen-swarm}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}

have() { [ -f "$1/scenes.npz" ] || [ -f "$1/config.json" ]; }

relabel() {  # relabel CHECKPOINT SEED EPISODES NONCOOP_FRACTION BATCH OUT
  have "$6" && return 0
  OMP_NUM_THREADS=1 "$PY" -m commgen_swarm.training.dagger --checkpoint "$1" --seed "$2" --episodes "$3" \
    --noncooperative-fraction "$4" --batch "$5" --euler-steps 1 --guidance 2.0 --max-steps 120 \
    --expert-radius-margin 0.1 --out "$6"
}

train() {  # train CONFIG OUTPUT_DIR [--set ...]
  have "$2/final" && return 0
  "$CLI" train "$1" "${@:3}"
}

# demonstrations: SA-CADRL planning with radii grown by 0.1 m (more clearance to imitate)
have data/cadrl_4agents_margin010 || "$CLI" collect --episodes 2000 --seed 0 --expert-radius-margin 0.1 \
  --out data/cadrl_4agents_margin010
# stage 1: behaviour cloning with the full loss (Eq. 15)
train training/configs/default.yaml runs/m1 --set output_dir=runs/m1
# stages 2-6: DAgger rounds (the expert relabels the states the current policy visits), fine-tune
relabel runs/m1/final 99 240 0.25 40 data/dagger_m1
train training/configs/dagger.yaml runs/m1-dagger
relabel runs/m1-dagger/final 98 240 0.25 40 data/dagger_m2
relabel runs/m1-dagger/final 97 200 0.6 40 data/dagger_m3
train training/configs/dagger2.yaml runs/m1-dagger2
relabel runs/m1-dagger2/final 96 300 0.25 50 data/dagger_m4
relabel runs/m1-dagger2/final 95 300 0.7 50 data/dagger_m5
train training/configs/dagger3.yaml runs/m1-dagger3
relabel runs/m1-dagger3/final 94 300 0.25 50 data/dagger_m6
relabel runs/m1-dagger3/final 93 400 0.8 50 data/dagger_m7
train training/configs/dagger4.yaml runs/m1-dagger4
relabel runs/m1-dagger4/final 92 300 0.25 50 data/dagger_m8
relabel runs/m1-dagger4/final 91 400 0.8 50 data/dagger_m9
train training/configs/dagger5.yaml runs/m1-dagger5
# stage 7 (beyond the paper: DAgger beyond 4 agents): the network alone (no filter) drives 4, 8 and
# 16 agents and 4 agents with 60% of steps silent; the expert labels its states
relabel_n() {  # relabel_n CHECKPOINT SEED EPISODES NONCOOP_FRACTION BATCH AGENTS DROPOUT OUT
  have "$8" && return 0
  OMP_NUM_THREADS=1 "$PY" -m commgen_swarm.training.dagger --checkpoint "$1" --seed "$2" --episodes "$3" \
    --noncooperative-fraction "$4" --batch "$5" --agents "$6" --dropout "$7" --euler-steps 1 --guidance 2.0 \
    --max-steps 120 --expert-radius-margin 0.1 --out "$8"
}
relabel_n runs/m1-dagger5/final 204 300 0.5 50 4 0.0 data/dagger_n4_a
relabel_n runs/m1-dagger5/final 202 300 0.3 50 4 0.6 data/dagger_n4_drop
relabel_n runs/m1-dagger5/final 201 300 0.3 50 8 0.0 data/dagger_n8_a
relabel_n runs/m1-dagger5/final 203 120 0.3 40 16 0.0 data/dagger_n16_a
train training/configs/multi_n.yaml runs/m1-dagger6n
# stages 8 and 9: two more rounds beyond 4 agents; the network alone (held messages) drives, SA-CADRL labels
relabel_n8() {  # relabel_n8 CHECKPOINT SEED EPISODES NONCOOP_FRACTION BATCH AGENTS DROPOUT OUT
  have "$8" && return 0
  OMP_NUM_THREADS=1 "$PY" -m commgen_swarm.training.dagger --checkpoint "$1" --seed "$2" --episodes "$3" \
    --noncooperative-fraction "$4" --batch "$5" --agents "$6" --dropout "$7" --max-steps 120 \
    --expert-radius-margin 0.1 --out "$8"
}
have runs/m1-dagger6n/held || "$PY" -m commgen_swarm.training.ship_checkpoint runs/m1-dagger6n/final runs/m1-dagger6n/held --refine-without-messages --message-hold 20
relabel_n8 runs/m1-dagger6n/held 801 300 0.8 50 4 0.0 data/dagger_r8_n4nc
relabel_n8 runs/m1-dagger6n/held 802 200 0.5 50 8 0.0 data/dagger_r8_n8
relabel_n8 runs/m1-dagger6n/held 803 120 0.3 40 16 0.0 data/dagger_r8_n16
relabel_n8 runs/m1-dagger6n/held 804 200 0.3 50 4 0.95 data/dagger_r8_n4drop
train training/configs/stage8.yaml runs/m1-dagger7
# stage 8 ships as checkpoints/commgen-local (messages of observations only):
#   python -m commgen_swarm.training.ship_checkpoint runs/m1-dagger7/final checkpoints/commgen-local --refine-without-messages --message-hold 20 --noise-scale 0.5
# the shared-frame pose in the messages (beyond the paper: ModelConfig.message_pose): stage 8 with the
# pose's new input columns at zero, a fine-tune on stage 8's data, then two DAgger rounds in which the
# pose network alone (noise 0.5, held messages) drove
ship() { have "$2" || "$PY" -m commgen_swarm.training.ship_checkpoint "$1" "$2" --refine-without-messages --message-hold 20 --noise-scale 0.5; }
have runs/pose-init/final || "$PY" -m commgen_swarm.training.pose_init runs/m1-dagger7/final runs/pose-init/final
train training/configs/stage8_pose.yaml runs/pose1
ship runs/pose1/final runs/pose1/ns05
relabel_n8 runs/pose1/ns05 1101 300 0.8 50 4 0.0 data/dagger_p1_n4nc
relabel_n8 runs/pose1/ns05 1103 120 0.3 40 16 0.0 data/dagger_p1_n16
relabel_n8 runs/pose1/ns05 1102 200 0.5 50 8 0.0 data/dagger_p1_n8
relabel_n8 runs/pose1/ns05 1104 200 0.3 50 4 0.95 data/dagger_p1_n4drop
train training/configs/stage8_pose2.yaml runs/pose2
ship runs/pose2/final runs/pose2/ns05
relabel_n8 runs/pose2/ns05 1201 300 0.8 50 4 0.0 data/dagger_p2_n4nc
relabel_n8 runs/pose2/ns05 1203 160 0.3 40 16 0.0 data/dagger_p2_n16
relabel_n8 runs/pose2/ns05 1202 250 0.5 50 8 0.0 data/dagger_p2_n8
relabel_n8 runs/pose2/ns05 1204 150 0.3 50 4 0.95 data/dagger_p2_n4drop
train training/configs/stage8_pose3.yaml runs/pose3
ship runs/pose3/final runs/pose3/ns05
# pose 4: a third round with the pose network driving (pose 3, shipped before this version), fine-tuned
# with and without an average of the weights (stage8_pose4_ema.yaml / stage8_pose4.yaml: no difference
# beyond noise; the averaged one drives the next round)
relabel_n8 runs/pose3/ns05 1301 300 0.8 50 4 0.0 data/dagger_p3_n4nc
relabel_n8 runs/pose3/ns05 1303 200 0.3 40 16 0.0 data/dagger_p3_n16
relabel_n8 runs/pose3/ns05 1302 250 0.5 50 8 0.0 data/dagger_p3_n8
relabel_n8 runs/pose3/ns05 1304 150 0.3 50 4 0.95 data/dagger_p3_n4drop
train training/configs/stage8_pose4.yaml runs/pose4
train training/configs/stage8_pose4_ema.yaml runs/pose4-ema
ship runs/pose4-ema/final runs/pose4-ema/ns05
# pose 5: a fourth round, pose 4 (averaged) driving
relabel_n8 runs/pose4-ema/ns05 1401 300 0.8 50 4 0.0 data/dagger_p4_n4nc
relabel_n8 runs/pose4-ema/ns05 1403 200 0.3 40 16 0.0 data/dagger_p4_n16
relabel_n8 runs/pose4-ema/ns05 1402 300 0.5 50 8 0.0 data/dagger_p4_n8
relabel_n8 runs/pose4-ema/ns05 1404 150 0.3 50 4 0.95 data/dagger_p4_n4drop
train training/configs/stage8_pose5.yaml runs/pose5
# pose 6: 8,000 more steps on the same data (no new round)
train training/configs/stage8_pose6.yaml runs/pose6
ship runs/pose6/final runs/pose6/ns05
# pose 7: a fifth round, pose 6 driving, now also 8 agents with 95% of steps silent
relabel_n8 runs/pose6/ns05 1501 300 0.8 50 4 0.0 data/dagger_p5_n4nc
relabel_n8 runs/pose6/ns05 1503 200 0.3 40 16 0.0 data/dagger_p5_n16
relabel_n8 runs/pose6/ns05 1502 300 0.5 50 8 0.0 data/dagger_p5_n8
relabel_n8 runs/pose6/ns05 1504 150 0.3 50 4 0.95 data/dagger_p5_n4drop
relabel_n8 runs/pose6/ns05 1505 150 0.3 50 8 0.95 data/dagger_p5_n8drop
train training/configs/stage8_pose7.yaml runs/pose7
ship runs/pose7/final runs/pose7/ns05
# clear 1 (shipped; beyond the paper): one round with pose 7 driving, then 3,000 steps from pose 7 with
# the plan-clearance loss (clearance_weight 20) on the 4-agent demonstrations and that round
relabel_n8 runs/pose7/ns05 1701 300 0.8 50 4 0.0 data/dagger_p7_n4nc
relabel_n8 runs/pose7/ns05 1702 300 0.5 50 8 0.0 data/dagger_p7_n8
relabel_n8 runs/pose7/ns05 1703 200 0.3 40 16 0.0 data/dagger_p7_n16
relabel_n8 runs/pose7/ns05 1704 150 0.3 50 4 0.95 data/dagger_p7_n4drop
train training/configs/stage8_clearance.yaml runs/clearance
ship runs/clearance/final runs/clearance/ns05
# clear 3 (shipped; beyond the paper): a round with clear 1 driving, then 3,000 steps from clear 1 with the
# clearance loss also on the decision each agent would take hearing nothing (clearance_silent_weight 6)
relabel_n8 runs/clearance/ns05 1801 300 0.8 50 4 0.0 data/dagger_c1_n4nc
relabel_n8 runs/clearance/ns05 1802 300 0.5 50 8 0.0 data/dagger_c1_n8
relabel_n8 runs/clearance/ns05 1803 200 0.3 40 16 0.0 data/dagger_c1_n16
relabel_n8 runs/clearance/ns05 1804 150 0.3 50 4 0.95 data/dagger_c1_n4drop
train training/configs/stage8_clear3_silent6.yaml runs/clear3-silent6
ship runs/clear3-silent6/final checkpoints/commgen-clear3  # the default 2026-12-22 to 12-25; the teacher below
# the default since 2026-12-25 ("clear 3, the filter distilled"; beyond the paper): a round with clear 3
# driving, then clear 3's guided decision, passed through the default filter where a message was heard
# (those rows weighted 16), distilled into one field evaluation (run at w = 1; its card)
relabel_n8 checkpoints/commgen-clear3 2601 300 0.8 50 4 0.0 data/dagger_c3_n4nc
relabel_n8 checkpoints/commgen-clear3 2602 300 0.5 50 8 0.0 data/dagger_c3_n8
relabel_n8 checkpoints/commgen-clear3 2603 200 0.3 40 16 0.0 data/dagger_c3_n16
relabel_n8 checkpoints/commgen-clear3 2604 150 0.3 50 4 0.95 data/dagger_c3_n4drop
train training/configs/distill_clear3_shield_heard16.yaml runs/distill-shield-heard16
echo "done: runs/distill-shield-heard16/final (ship it as it is: cp runs/distill-shield-heard16/final/{config.json,model.safetensors} checkpoints/commgen-default/)"
# tried beside it (docs/POLICY.md): --set distill_shield_weight=4 (weaker), and the silent-mover filter
#   train training/configs/distill_clear3_shield_silent.yaml runs/distill-shield-silent
# the other fine-tunes of clear 1 on the same round (tried, not shipped; docs/POLICY.md): without the silent
# clearance (stage8_clear3.yaml), with the look-ahead (stage8_clear3_hold.yaml), silent weight 3 and 10
# (stage8_clear3_silent3.yaml, stage8_clear3_silent.yaml)
# checkpoints/commgen-distilled (2026-12-22, beyond the paper, not the default): clear 3's guided decision
# (without the filter)
# distilled into one field evaluation (run at w = 1; level quality, 1.1-1.6x batched evaluation; its card).
# It trains on the 4-agent demonstrations and the round above (dagger_c1_*; clear 1 was runs/clearance/ns05)
train training/configs/distill_clear3.yaml runs/distill-clear3-6k   # (--set steps=3000 for the 3,000-step row)
echo "done: runs/distill-clear3-6k/final (ship it as it is: cp runs/distill-clear3-6k/final/{config.json,model.safetensors} checkpoints/commgen-distilled/)"
# other distillations tried (not shipped; docs/POLICY.md):
#   train training/configs/distill_clear3_shield.yaml runs/distill-shield    (the filter distilled in too)
#   train training/configs/distill_clear3_shield_heard.yaml runs/distill-shield-heard
# and from clear 3 (2026-12-22, not shipped): arrived senders left out in training too (stage8_clear4_ia.yaml,
# stage8_clear4_ia_1k.yaml) and their control (stage8_clear4_control.yaml)
# pose 8 (tried, not shipped: validation mean .874 against pose 7's .867, within noise; model card): a sixth round
#   relabel_n8 runs/pose7/ns05 1601 300 0.8 50 4 0.0 data/dagger_p6_n4nc    (ship runs/pose7/final runs/pose7/ns05 first)
#   relabel_n8 runs/pose7/ns05 1603 300 0.3 40 16 0.0 data/dagger_p6_n16
#   relabel_n8 runs/pose7/ns05 1602 300 0.5 50 8 0.0 data/dagger_p6_n8
#   relabel_n8 runs/pose7/ns05 1605 150 0.3 50 8 0.95 data/dagger_p6_n8drop
#   train training/configs/stage8_pose8.yaml runs/pose8
# the other fine-tunes of pose 7 on the same data (tried, not shipped; docs/POLICY.md): the control, the
# neighbour match (nothing), train-time message loss 0.5 / 0.3 (a trade: +.05 at N=4 with non-cooperative
# agents, -.01-.03 at 8-16), and with the clearance loss: message loss 0.5 on top (worse);
# clear 2 (level with clear 1): the clear-3 round above, then stage8_clearance2.yaml
#   train training/configs/stage8_clearance2.yaml runs/clearance2
#   train training/configs/stage8_match_control.yaml runs/match-control
#   python -m commgen_swarm.training.pose_init runs/pose7/final runs/match-init/final --match
#   train training/configs/stage8_match.yaml runs/match
#   train training/configs/stage8_linkdrop.yaml runs/linkdrop; train training/configs/stage8_linkdrop03.yaml runs/linkdrop03
#   train training/configs/stage8_linkdrop4.yaml runs/linkdrop4    (the loss in 4-agent scenes only)
# stage 9 (tried, not shipped: it bought nothing on the validation seeds; model card): the same from runs/m1-dagger7/final with
#   seeds 901 (300 eps, nc 0.8, 4 agents), 903 (160, nc 0.3, 16 agents), 902 (250, nc 0.5, 8 agents)
#   -> data/dagger_r9_n4nc, _n16, _n8; then: commgen-swarm train training/configs/stage9.yaml
