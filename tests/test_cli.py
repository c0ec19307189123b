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
