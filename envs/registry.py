"""The task registry: every supported task by short name, with a natural-language instruction.

Meta-World v3 tasks are named without the version suffix (``drawer-open`` means ``drawer-open-v3``);
dm_control tasks are ``domain-task`` (``cheetah-run``).
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass

from moto_rl.errors import InputError

METAWORLD_INSTRUCTIONS: dict[str, str] = {
    "assembly": "put the ring on the peg",
    "basketball": "dunk the basketball into the basket",
    "bin-picking": "pick the puck from one bin and place it into the other bin",
    "box-close": "grasp the lid and close the box",
    "button-press-topdown": "press the button from the top",
    "button-press-topdown-wall": "press the button from the top, behind the wall",
    "button-press": "press the button",
    "button-press-wall": "press the button behind the wall",
    "coffee-button": "push the button on the coffee machine",
    "coffee-pull": "pull the mug out of the coffee machine",
    "coffee-push": "push the mug under the coffee machine",
    "dial-turn": "rotate the dial 180 degrees",
    "disassemble": "pick the ring off the peg",
    "door-close": "close the door",
    "door-lock": "lock the door by rotating the lock clockwise",
    "door-open": "open the door",
    "door-unlock": "unlock the door by rotating the lock counter-clockwise",
    "hand-insert": "insert the gripper into the hole",
    "drawer-close": "close the drawer",
    "drawer-open": "open the drawer",
    "faucet-open": "rotate the faucet counter-clockwise",
    "faucet-close": "rotate the faucet clockwise",
    "hammer": "hammer the nail into the wall",
    "handle-press-side": "press the handle down sideways",
    "handle-press": "press the handle down",
    "handle-pull-side": "pull the handle up sideways",
    "handle-pull": "pull the handle up",
    "lever-pull": "pull the lever up",
    "pick-place-wall": "pick the puck, go over the wall and place it at the goal",
    "pick-out-of-hole": "pick the puck up out of the hole",
    "pick-place": "pick the puck and place it at the goal",
    "plate-slide": "slide the plate into the cabinet",
    "plate-slide-side": "slide the plate into the cabinet sideways",
    "plate-slide-back": "slide the plate out of the cabinet",
    "plate-slide-back-side": "slide the plate out of the cabinet sideways",
    "peg-insert-side": "insert the peg sideways into the hole",
    "peg-unplug-side": "unplug the peg sideways",
    "soccer": "kick the ball into the goal",
    "stick-push": "grasp the stick and push the box with it",
    "stick-pull": "grasp the stick and pull the box with it",
    "push": "push the puck to the goal",
    "push-wall": "push the puck around the wall to the goal",
    "push-back": "push the puck back to the goal",
    "reach": "reach the goal position",
    "reach-wall": "reach the goal position behind the wall",
    "shelf-place": "pick the puck and place it onto the shelf",
    "sweep-into": "sweep the puck into the hole",
    "sweep": "sweep the puck off the table",
    "window-open": "push the window open",
    "window-close": "push the window closed",
}

# domain-task -> (instruction, success criterion or None). The criterion is documented in the README.
DMC_INSTRUCTIONS: dict[str, str] = {
    "cheetah-run": "run forward as fast as possible",
    "walker-walk": "walk forward upright",
    "walker-stand": "stand up and stay upright",
    "reacher-easy": "move the arm tip to the target",
    "finger-spin": "spin the body with the finger",
    "cartpole-swingup": "swing the pole up and balance it",
    "cartpole-balance": "keep the pole balanced upright",
    "manipulator-bring_ball": "bring the ball to the target",
    "cup-catch": "swing the ball up and catch it in the cup",
    "hopper-stand": "stand up on one leg",
    "pendulum-swingup": "swing the pendulum up and hold it",
}


@dataclass(frozen=True)
class TaskSpec:
    name: str          # short name, e.g. "drawer-open"
    suite: str         # "metaworld" | "dmc"
    instruction: str
    env_id: str        # suite-native id: "drawer-open-v3" or "cheetah-run"

    @property
    def domain(self) -> str:
        """dm_control domain (``ball_in_cup`` for ``cup-catch``)."""
        domain = self.env_id.split("-", 1)[0]
        return _DMC_DOMAIN_ALIASES.get(domain, domain)

    @property
    def dmc_task(self) -> str:
        return self.env_id.split("-", 1)[1]


# Short names whose dm_control domain is spelled differently.
_DMC_DOMAIN_ALIASES = {"cup": "ball_in_cup"}


TASKS: dict[str, TaskSpec] = {
    **{n: TaskSpec(n, "metaworld", i, f"{n}-v3") for n, i in METAWORLD_INSTRUCTIONS.items()},
    **{n: TaskSpec(n, "dmc", i, n) for n, i in DMC_INSTRUCTIONS.items()},
}
SUITES = ("metaworld", "dmc")


def list_tasks(suite: str | None = None) -> list[str]:
    if suite is not None and suite not in SUITES:
        raise InputError(f"unknown suite {suite!r}; allowed: {list(SUITES)}")
    return [n for n, s in TASKS.items() if suite is None or s.suite == suite]


def get_task(name: str) -> TaskSpec:
    """Look a task up by short name; ``-v3`` suffixes are accepted for Meta-World."""
    key = name[:-3] if name.endswith("-v3") else name
    if key in TASKS:
        return TASKS[key]
    close = difflib.get_close_matches(key, list(TASKS), n=5, cutoff=0.5)
    hint = f"closest valid names: {close}" if close else "see `moto-rl tasks` for the full list"
    raise InputError(f"unknown task {name!r}; {hint}")


def resolve_tasks(spec: str | list[str]) -> list[TaskSpec]:
    """``"all"`` (all Meta-World), ``"dmc"`` (all dm_control), or comma-separated names."""
    names = spec if isinstance(spec, list) else [s.strip() for s in spec.split(",") if s.strip()]
    out: list[TaskSpec] = []
    for n in names:
        if n in ("all", "metaworld"):
            out += [TASKS[t] for t in list_tasks("metaworld")]
        elif n == "dmc":
            out += [TASKS[t] for t in list_tasks("dmc")]
        else:
            out.append(get_task(n))
    if not out:
        raise InputError(f"no tasks in {spec!r}")
    return list(dict.fromkeys(out))


def instruction_for(name: str) -> str:
    return get_task(name).instruction
