# The paper's method in this project's plan space (checkpoints/commgen-paper-plan): paper.yaml but for
# the action space, [speed / v_pref, heading from the goal direction] standardised (model.action_space:
# plan, beyond the paper) instead of the paper's raw [speed, heading change]. Otherwise as the paper:
#   messages m_i = M(o_i) only (no pair geometry: I and alpha see the two learned messages),
#   S = 5 Euler steps with the warm start of Eqs. 17-18 (alpha = 1 - 1/S = 0.8), guidance w = 1,
#   no safety filter, trained on 4-agent SA-CADRL demonstrations only with the paper's losses
#   (Eq. 15: L_CFM + l1 L_UFM + l2 L_aux + L_intent), no DAgger.
#   commgen-swarm train training/configs/paper_plan.yaml
data: data/cadrl_4agents_margin010
output_dir: runs/paper_plan
model:
  horizon: 8
  action_space: plan
  message_dim: 32
  comm_dim: 64
  comm_hidden: 128
  pair_geometry: false
  field_hidden: 256
  field_layers: 2
inference:
  euler_steps: 5
  guidance_weight: 1.0
  refine_without_messages: true
lambda_1: 0.5
lambda_2: 0.5
lr: 1.0e-3
batch_scenes: 128
steps: 20000
warmup_steps: 300
eval_every: 2000
checkpoint_every: 2000
eval_agent_counts: [4, 6, 8]
eval_episodes: 40
seed: 0
device: cpu
num_threads: 2
