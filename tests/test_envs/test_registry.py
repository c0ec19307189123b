import pytest

from moto_rl.envs import TASKS, get_task, instruction_for, list_tasks, resolve_tasks


def test_all_metaworld_tasks_have_instructions():
    import metaworld

    names = list_tasks("metaworld")
    assert len(names) == 50
    assert {f"{n}-v3" for n in names} == set(metaworld.ALL_V3_ENVIRONMENTS)
    assert all(TASKS[n].instruction for n in names)
    assert instruction_for("drawer-open") == "open the drawer"
    assert get_task("drawer-open-v3").name == "drawer-open"


def test_dmc_tasks_exist_in_dm_control():
    from dm_control import suite

    names = list_tasks("dmc")
    assert len(names) >= 8
    for n in names:
        spec = TASKS[n]
        assert (spec.domain, spec.dmc_task) in suite.ALL_TASKS, n
        assert spec.instruction


def test_unknown_task_lists_closest_names():
    with pytest.raises(ValueError, match=r"unknown task 'drawer-opn'.*'drawer-open'"):
        get_task("drawer-opn")
    with pytest.raises(ValueError, match="unknown suite"):
        list_tasks("atari")


def test_resolve_tasks():
    assert len(resolve_tasks("all")) == 50
    assert [s.name for s in resolve_tasks("reach, cheetah-run")] == ["reach", "cheetah-run"]
    assert len(resolve_tasks("dmc")) == len(list_tasks("dmc"))


def test_policy_instruction_prefers_the_fine_tuning_instruction():
    from types import SimpleNamespace

    from moto_rl.envs.evaluate import policy_instruction

    tuned = SimpleNamespace(config=SimpleNamespace(tasks={"drawer-open": "pull the drawer out"}))
    assert policy_instruction(tuned, "drawer-open") == "pull the drawer out"
    assert policy_instruction(tuned, "reach") == get_task("reach").instruction
    with pytest.raises(ValueError, match="nope"):
        policy_instruction(tuned, "nope")
