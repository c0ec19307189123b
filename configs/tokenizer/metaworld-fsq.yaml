# `moto-rl pretrain-tokenizer --config tokenizer/metaworld-fsq --data DIR`: the CPU-default tokenizer
# with the FSQ quantizer (levels 8 x 4 x 4 = 128 codes) at a learning rate of 1.2e-3, on the
# prior pipeline's Meta-World episodes (DIR = the recipe's data folder) with its five held-out tasks
# excluded. 4500 steps x 32 pairs fit the 60 CPU minutes of the tokenizer benchmark on one thread
# (benchmarks/RESULTS.md, "FSQ at a learning rate of 1.2e-3"). Not the shipped prior's tokenizer:
# that one is the VQ codebook of configs/pretrain/metaworld.yaml, and its Moto-GPT reads VQ ids.
dt: 8
exclude_tasks: button-press-wall,door-close,faucet-close,plate-slide-back-side,window-close
heldout_fraction: 0.1
motion_weight: 4.0
model:
  quantizer: fsq
  dead_code_restart: false
train: {steps: 4500, batch_size: 32, eval_every: 500, ckpt_every: 250, threads: 1, max_minutes: 60}
optim: {lr: 0.0012, warmup_steps: 300, weight_decay: 0.0001}
