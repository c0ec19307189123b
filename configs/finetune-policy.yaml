# Defaults of `moto-rl finetune-policy` (applied when no --config is given; flags override them).
# The paper's co-fine-tuning on expert demos: Eq. 3 with the official loss weights and mask rate.
demos: 10
val_demos: 2
init: prior
steps: 2
mask_probability: 0.5
motion_loss_weight: 1.0
arm_loss_weight: 100.0
gripper_loss_weight: 1.0
mode: readout
train:
  steps: 1500
  batch_size: 32
optim:
  lr: 3.0e-4
  warmup_steps: 100
