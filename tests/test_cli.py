import pytest

from moto_rl.cli import main


def test_tasks_lists_both_suites(capsys):
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    assert "drawer-open" in out and "cheetah-run" in out


def test_unknown_command(capsys):
    assert main(["colect"]) == 2
    assert "did you mean 'collect'" in capsys.readouterr().err


def test_collect_cli(tmp_path):
    assert main(["collect", "--task", "reach", "--episodes", "1", "--max-steps", "6", "--image-size", "32",
                 "--out", str(tmp_path), "--progress", "false"]) == 0
    assert (tmp_path / "reach" / "expert" / "000000.npz").is_file()


@pytest.mark.parametrize("command", ["collect", "train"])
def test_bad_input_found_by_the_run_is_an_error_line_not_a_traceback(command, capsys, monkeypatch, tmp_path):
    monkeypatch.delenv("MOTO_RL_TRACEBACK", raising=False)
    assert main([command, "--task", "drawer-opn", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"moto-rl {command}: error: unknown task 'drawer-opn'" in err and "'drawer-open'" in err
    assert "Traceback" not in err and "MOTO_RL_TRACEBACK=1" in err
    monkeypatch.setenv("MOTO_RL_TRACEBACK", "1")
    with pytest.raises(ValueError, match="unknown task 'drawer-opn'"):
        main([command, "--task", "drawer-opn", "--out", str(tmp_path)])


def test_missing_folder_is_an_error_line_and_other_errors_keep_their_traceback(capsys, monkeypatch, tmp_path):
    """A missing checkpoint folder is bad input (one line, exit 2); a ValueError that is not an
    InputError (a bug, a NaN deep in torch) is not dressed up as one."""
    import moto_rl.commands.eval_policy as eval_policy

    monkeypatch.delenv("MOTO_RL_TRACEBACK", raising=False)
    assert main(["eval", "--policy", str(tmp_path / "nope"), "--task", "drawer-open"]) == 2
    err = capsys.readouterr().err
    assert "moto-rl eval: error:" in err and "nope" in err and "config.json not found" in err

    def broken(cfg):
        raise ValueError("boom")

    monkeypatch.setattr(eval_policy, "run", broken)
    with pytest.raises(ValueError, match="boom"):
        main(["eval", "--policy", str(tmp_path / "nope"), "--task", "drawer-open"])


def test_checkpoint_that_does_not_match_its_config_is_an_input_error(tmp_path):
    import json

    from moto_rl.errors import InputError
    from moto_rl.models.gpt import MotoGPT
    from tests.tiny_prior import tiny_prior

    tiny_prior().gpt.save_pretrained(tmp_path / "gpt")
    cfg_file = tmp_path / "gpt" / "config.json"
    cfg = json.loads(cfg_file.read_text())
    cfg["n_embd"] = 2 * cfg["n_embd"]
    cfg_file.write_text(json.dumps(cfg))
    with pytest.raises(InputError, match="does not match its config"):
        MotoGPT.from_pretrained(tmp_path / "gpt")
