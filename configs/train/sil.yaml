# Grouped self-imitation (`--algo sil`): MotoReward ranks each group of 4 consecutive tries from one
# start state; a group's best joins the imitation clips when its return is above the median of the
# last ranked episodes; imitation alone trains, half of each batch from the demos, no RL gradient.
# Stage 2 of the two-stage recipe (README, "moto-rl train"): from the 3-demo policy after 50k frames
# of `--config train/bc` (0.83-0.84), 0.97 / 0.91 / 0.90 / 0.94 on 100 fresh episodes over 4 seeds
# under the default reset stride (0.99 / 1.00 from an earlier start; 0.86 / 0.71 for two seeds
# under the legacy stride 1; benchmarks/RESULTS.md). Those runs kept at most 32 rollouts, the oldest
# dropped; from a second start (0.80), where that cap gave 0.85 / 0.76 / 0.74, holding every kept
# rollout gave 0.96 / 0.92 / 0.93 on the same 3 seeds (session 50), hence keep 128 here since then;
# from a third start (0.84) it gave 0.84 / 0.94 / 0.97 / 0.96 / 0.94 / 0.86 / 0.92 / 0.99 / 0.92 / 0.83 over 10 seeds (sessions 54-58).
base: train
algo: sil
bc_schedule: constant
self_imitation_top: 0.5          # the median cut
self_imitation_group: 4          # tries per start state
self_imitation_start: 32         # episodes ranked before any is kept
self_imitation_demo_share: 0.5   # share of each imitation batch drawn from the demos
self_imitation_keep: 128         # every kept rollout (a run keeps ~70-80); 32 until session 50
