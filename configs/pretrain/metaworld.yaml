# `moto-rl pretrain --config pretrain/metaworld`: the recipe of the shipped prior "moto-metaworld".
# 50 Meta-World v3 tasks at 64 px (camera "corner"), 5 held out of all training (each has a sibling
# task in training, so held-out scores test transfer to a new instruction on a familiar scene).
suite: metaworld
tasks: all
heldout_tasks: button-press-wall,door-close,faucet-close,plate-slide-back-side,window-close
# Moto-GPT trains on 50 expert episodes per task; the shipped tokenizer was trained on the first 25
# (seeds 0-24): to regenerate it exactly, first run with --policies expert:25,noisy:10,random:5
# --stop_after tokenizer, then with this file as it is (collect adds experts 25-49, README).
policies: expert:50,noisy:10,random:5
collect:
  frame_step: 2
  image_size: 64
  max_steps: 200
  stop_after_success: 16
  noise: 0.6
  repeat_prob: 0.3
  progress: false
tokenizer:
  dt: 8
  heldout_fraction: 0.1
  motion_weight: 4.0
  model: {vq_warmup_steps: 1000}
  train: {steps: 4500, batch_size: 32, eval_every: 500, ckpt_every: 250, threads: 2, progress: false, max_minutes: 55}
  optim: {lr: 0.0003, warmup_steps: 300, weight_decay: 0.0001}
gpt:
  dt: 8
  heldout_fraction: 0.1
  instruction_dropout: 0.1
  instruct: success   # episodes that never succeed (random, failed noisy) are trained without instruction
  paraphrases: paraphrases/metaworld   # half the instructed samples use one of three paraphrases
  paraphrase_prob: 0.5
  model: {act_pred: false, sequence_length: 8}
  train: {steps: 3000, batch_size: 32, eval_every: 500, ckpt_every: 250, threads: 2, progress: false, max_minutes: 40}
  optim: {lr: 0.0005, warmup_steps: 200, weight_decay: 0.0001}
score: pmi             # ranking: measured best in benchmarks/RESULTS.md
reward_score: pmi       # MotoReward
contrast_weight: 1.0
