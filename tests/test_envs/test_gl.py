import logging

from moto_rl.envs import gl


def test_respects_user_choice(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert gl.select_gl_backend() == "osmesa"


def test_falls_back_to_osmesa(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(gl, "_loadable", lambda b: b == "osmesa")
    assert gl.select_gl_backend() == "osmesa"
    import os

    assert os.environ["MUJOCO_GL"] == "osmesa"


def test_no_backend_says_what_to_install(monkeypatch, caplog):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(gl, "_loadable", lambda b: False)
    with caplog.at_level(logging.WARNING):
        assert gl.select_gl_backend() is None
    assert "apt-get install libegl1" in caplog.text and "libosmesa6" in caplog.text
    err = gl.render_error(RuntimeError("boom"))
    assert "boom" in str(err) and "libosmesa6" in str(err)
