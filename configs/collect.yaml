# Defaults for `moto-rl collect` (the pixel env's defaults: 64 px, camera "corner").
episodes: 10
policy: expert
frame_step: 2
image_size: 64
max_steps: 200
stop_after_success: 16
noise: 0.6
repeat_prob: 0.3
