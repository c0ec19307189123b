# Defaults of `moto-rl train` (applied when no --config is given; flags override them).
# The recipe: PPO + imitation on the co-fine-tuned Moto policy, MotoReward only, 50k env frames.
algo: ppo
reward: moto
reward_context: chunked   # MotoReward windows: chunked (KV-cached, the ranker's) | sliding
reward_cap: none          # none | demos: no pair of MotoReward pays more than the demos earned there
frames: 50000
max_steps: 125   # about the expert's episode (drawer-open: 102-108 env steps) + 15%: the prior never saw
                 # motion long after success, and over 200 steps its return stops telling success apart
eval_every: 4000
eval_episodes: 10
final_episodes: 50   # at the end: start and final policy on 50 fresh episodes (seeds 100000 on)
ckpt_every: 4000
finetune_steps: 1500
bc_weight: 1.0
bc_final: 0.1
bc_schedule: linear
bc_decay_frames: 50000
motion_weight: 0.1
demos: 10
action_std: 0.1   # exploration noise at the start of RL; co-fine-tuning leaves 0.3, where sampled
                  # rollouts succeed ~0.6 while the mean action succeeds 0.9 (benchmarks/RESULTS.md)
ppo:
  frames_per_batch: 2000   # 16 episodes per update
  lmbda: 1.0               # episode-level credit: the reward's signal comes where the drawer opens
  epochs: 4
  minibatch_size: 100
  lr: 3.0e-5
  critic_lr: 3.0e-4
  entropy_coeff: 1.0e-3
sac:
  frames_per_batch: 250    # two 125-step episodes
  updates_per_batch: 16    # what every SAC benchmark ran (benchmarks/RESULTS.md); 62 is ~4x slower on CPU
  warmup_frames: 1000
  ref_kl_coeff: 0.1        # KL to the start policy on each replay sample: without it the twin critics push
                           # every state one way and success falls to 0 by 8k frames; with it 1.00 at 50k
  batch_size: 64
  lr: 3.0e-5
  critic_lr: 3.0e-4
