"""Commands that combine layers (they may import ``moto_rl.envs``; the core never does)."""
