"""Small shared helpers: devices, seeding, atomic file writes."""
from moto_rl.utils.device import resolve_device, resolve_dtype
from moto_rl.utils.io import atomic_write_bytes, atomic_save_safetensors, atomic_write_text
from moto_rl.utils.seeding import set_seed

__all__ = [
    "resolve_device", "resolve_dtype", "set_seed",
    "atomic_write_bytes", "atomic_write_text", "atomic_save_safetensors",
]
