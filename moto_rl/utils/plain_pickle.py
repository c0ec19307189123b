"""Reading a pickle someone else wrote without running their code.

Some library formats we resume from hold a small pickle (torchrl's replay buffer writes its
prefetch queue's state to ``prefetch.pkl`` and reads it back with ``pickle.load``). Unpickling
runs whatever callables the file names, so before such a file is read we check, without
executing anything, that it holds plain data only: containers, numbers, strings (and bytes, from protocol 3 on)."""
from __future__ import annotations

import os
import pickletools
from pathlib import Path

# the opcodes that name a Python object or call one; a pickle without them builds plain data only
CODE_OPCODES = frozenset({"GLOBAL", "STACK_GLOBAL", "INST", "OBJ", "REDUCE", "NEWOBJ", "NEWOBJ_EX",
                          "BUILD", "EXT1", "EXT2", "EXT4", "PERSID", "BINPERSID"})


def check_plain_pickle(path: str | os.PathLike) -> None:
    """Raise ``ValueError`` unless the pickle at ``path`` holds plain data only.

    The check reads the opcodes (``pickletools.genops``) and executes none of them."""
    path = Path(path)
    try:
        ops = {op.name for op, _, _ in pickletools.genops(path.read_bytes())}
    except Exception as e:  # genops raises ValueError on garbage, and others on truncated files
        raise ValueError(f"{path} is not a readable pickle: {e}") from e
    found = sorted(ops & CODE_OPCODES)
    if found:
        raise ValueError(f"{path} names or calls Python objects (pickle opcodes {', '.join(found)}); only "
                         "plain data (containers, numbers, strings) is allowed, so it was not loaded. "
                         "Delete the file if you trust the rest of the checkpoint, or start the run afresh")
