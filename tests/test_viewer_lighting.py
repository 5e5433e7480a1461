"""The scene's environment lighting (viewer/lighting.py): what the viewer asks viser for, and the
``--environment`` option of `fleet viewer`, `fleet demo` and `fleet replay`."""

from __future__ import annotations

import pytest

from viewer.lighting import ENVIRONMENTS, configure_environment


class _Scene:
    def __init__(self) -> None:
        self.calls: list[dict] = []

    def configure_environment_map(self, **kw) -> None:  # (viser's SceneApi method, keyword use)
        self.calls.append(kw)


class _Server:
    def __init__(self) -> None:
        self.scene = _Scene()


def test_none_asks_for_no_map_and_a_preset_for_that_preset():
    s = _Server()
    configure_environment(s)
    configure_environment(s, environment="none")
    configure_environment(s, environment="city")
    assert s.scene.calls == [{"hdri": None}, {"hdri": None}, {"hdri": "city"}]


def test_an_unknown_name_is_refused_and_nothing_is_sent():
    s = _Server()
    with pytest.raises(ValueError, match="environment must be one of none, apartment"):
        configure_environment(s, environment="moon")
    assert s.scene.calls == []


def test_the_presets_are_vipers_own():
    """Every name but "none" is one viser accepts (its signature's Literal), and all of them are
    offered."""
    import inspect
    import typing

    import viser

    ann = inspect.signature(viser.SceneApi.configure_environment_map).parameters["hdri"].annotation
    if isinstance(ann, str):  # (postponed annotations)
        import re

        names = set(re.findall(r"'([a-z]+)'", ann))
    else:
        names = {a for arg in typing.get_args(ann) for a in typing.get_args(arg)}
    assert ENVIRONMENTS[0] == "none"
    assert set(ENVIRONMENTS[1:]) == names


@pytest.mark.parametrize("module", ["viewer.app", "viewer.demo"])
def test_the_option_defaults_to_none_and_refuses_other_names(module, capsys):
    import importlib

    parser = importlib.import_module(module).build_parser()
    assert parser.parse_args([]).environment == "none"
    assert parser.parse_args(["--environment", "sunset"]).environment == "sunset"
    with pytest.raises(SystemExit):
        parser.parse_args(["--environment", "moon"])
    assert "invalid choice: 'moon'" in capsys.readouterr().err


def test_replay_refuses_an_unknown_environment(capsys, tmp_path):
    from viewer.replay import main

    with pytest.raises(SystemExit):
        main([str(tmp_path / "x.mcap"), "--environment", "moon"])
    assert "invalid choice: 'moon'" in capsys.readouterr().err

