"""Configuration: config/default.toml documents exactly the defaults; bad keys and values are refused
with one line naming them; environment overrides for containers."""
import tomllib
from pathlib import Path

import pytest

from physkel.service.config import DEFAULTS, ConfigError, load

REPO = Path(__file__).resolve().parents[1]


def test_default_toml_is_the_defaults():
    with open(REPO / "config/default.toml", "rb") as f:
        assert tomllib.load(f) == DEFAULTS


@pytest.mark.parametrize("text,message", [
    ("[detector]\nalfa = 3\n", "unknown key detector.alfa"),
    ("[detectors]\nalpha = 3\n", "unknown section [detectors]"),
    ("[detector]\nalpha = -1\n", "detector.alpha: expected a number in [0.5, 20.0], got -1"),
    ("[body]\nheight = 'tall'\n", "body.height: expected \"auto\" or a number"),
    ("[zenoh]\nlisten = 'tcp/1.2.3.4:7447'\n", "zenoh.listen: expected a list of Zenoh endpoints"),
    ("[gravity]\nvector = [0, -1, 0]\n", "gravity.vector: expected a gravity of about 9.81"),
    ("[sensor]\nid = 'a/b'\n", "sensor.id: expected a non-empty name"),
    ("not toml at all [", "not valid TOML"),
])
def test_bad_files_are_refused_in_one_line(tmp_path, text, message):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load(path)
    assert message in str(e.value) and str(path) in str(e.value) and "\n" not in str(e.value)


def test_precedence_file_then_environment_then_command_line(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[sensor]\nid = 'from_file'\n[detector]\nalpha = 4.0\n")
    env = {"PHYSKEL_SENSOR_ID": "from_env", "PHYSKEL_ZENOH_LISTEN": '["tcp/127.0.0.1:9999"]', "HOME": "/x"}
    c = load(path, {"detector": {"alpha": 5.0}}, environ=env)
    assert c["sensor"]["id"] == "from_env" and c["detector"]["alpha"] == 5.0
    assert c["zenoh"]["listen"] == ["tcp/127.0.0.1:9999"]
    with pytest.raises(ConfigError, match="PHYSKEL_NOPE_X: unknown section"):
        load(None, environ={"PHYSKEL_NOPE_X": "1"})
