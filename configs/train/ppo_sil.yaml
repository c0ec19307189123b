# PPO + imitation on top of grouped self-imitation (`--config train/ppo_sil`): the sil preset's
# kept set (MotoReward ranks each group of 4 tries from one start state, a group's best above the
# median is imitated, half of each imitation batch from the demos), plus PPO's policy gradient with
# group-relative advantages (every frame gets its episode's MotoReward return minus its group's
# mean, as GRPO and RLOO compute them) at a small learning rate, the imitation term on its own Adam.
# Stage 2 of the two-stage recipe like train/sil (README, "moto-rl train"). From the 0.84 start,
# 50k env frames, seeds 0-5 (sessions 62-65): 0.96 / 0.91 / 0.85 / 0.97 / 0.80 / 0.64 on 100 fresh
# episodes (mean 0.855), where the same form with GAE advantages ended at 0.66 / 0.79 / 0.89 / 1.00 /
# 0.94 / 0.85 (mean 0.855) and sil alone at 0.84 / 0.94 / 0.97 / 0.96 / 0.94 / 0.86 (mean 0.918;
# benchmarks/RESULTS.md): on average the RL gradient here costs against train/sil.
base: train/sil
algo: ppo
ppo:
  lr: 3.0e-6              # PPO's steps small: in one Adam a term's weight sets only its share of the direction
  imitation_lr: 3.0e-5    # the imitation term (demos and kept rollouts) on its own Adam
  advantage: group        # the within-state comparison grouped sil makes, not GAE's critic
  advantage_norm: batch   # a group whose tries scored alike gets small steps
