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
