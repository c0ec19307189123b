# A minutes-long end-to-end run of the whole pipeline (tests and a first look), tiny sizes.
tasks: reach,drawer-open,button-press
heldout_tasks: button-press
policies: expert:2,random:1
collect: {frame_step: 2, image_size: 32, max_steps: 24, progress: false}
tokenizer:
  dt: 4
  heldout_fraction: 0.3
  eval_pairs: 32
  model:
    image_size: 32
    vision: {image_size: 32, patch_size: 8, hidden_size: 32, num_layers: 1}
    mformer_hidden_size: 32
    mformer_num_layers: 1
    mformer_intermediate_size: 64
    decoder_hidden_size: 32
    decoder_num_layers: 1
    decoder_intermediate_size: 64
    vq_warmup_steps: 4
  train: {steps: 8, batch_size: 8, eval_every: 4, ckpt_every: 4, progress: false}
gpt:
  dt: 4
  heldout_fraction: 0.3
  eval_clips: 16
  model:
    n_layer: 1
    n_head: 2
    n_embd: 32
    sequence_length: 3
    act_pred: false
    img_feat_dim: 32
    patch_feat_dim: 32
    vision: {image_size: 32, patch_size: 8, hidden_size: 32, num_layers: 1}
  train: {steps: 6, batch_size: 8, eval_every: 3, ckpt_every: 3, progress: false}
