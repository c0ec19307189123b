# Imitation alone (`--algo bc`): the demos' imitation term on PPO's update schedule, no env steps,
# no reward, the imitation weight held at 1. Stage 1 of the two-stage recipe
# (README, "moto-rl train"): it turns the co-fine-tuned start into a longer co-fine-tuned one,
# from which stage 2 (`--config train/sil`) ranks its rollouts with MotoReward.
base: train
algo: bc
bc_schedule: constant
