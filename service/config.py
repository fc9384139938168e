"""Configuration in one place: the defaults (mirrored, key for key, by config/default.toml), loading of
TOML files on top of them, and validation that names the bad key in one line.

Every key has the range of values the code can run with (a blend of 0 s would divide by zero in every
step, a window shorter than the detector's 15 frames would never judge a joint), so a configuration that
loads is one the service can run. A Zenoh `config_file` is read here too: a missing or invalid file is
refused at load, and its mode, listen and connect endpoints and multicast scouting are kept unless our own
keys set them explicitly (a TOML file, PHYSKEL_* or the command line), so a TLS listener declared only in
the JSON5 file stays."""
from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path

DEFAULTS: dict = {
    "sensor": {"id": "kinect0", "source": "auto"},
    "body": {"height": "auto", "mass": "auto", "sex": "male", "inertia": "de_leva"},
    "gravity": {"vector": "auto"},
    "detector": {"alpha": 3.0, "online_alpha": 5.0, "window": 2.0},
    "repair": {"horizon": 1.0, "damping": 0.05, "blend": 0.05, "max_speed": 10.0},
    "zenoh": {"mode": "peer", "listen": ["tcp/127.0.0.1:7447"], "connect": [], "multicast_scouting": False,
              "config_file": ""},
    "publish": {"congestion_control": "drop", "priority": "real_time", "express": True, "status_period": 1.0},
    "logging": {"level": "info", "format": "auto"},
}
ENV_PREFIX = "PHYSKEL_"   # PHYSKEL_<SECTION>_<KEY>=<TOML value>, e.g. PHYSKEL_SENSOR_ID='"kinect1"'
DRIVER_VARIABLES = {"PHYSKEL_OPENNI2_LIB", "PHYSKEL_NITE2_DIR", "PHYSKEL_FREENECT_LIB"}   # the drivers' own




class ConfigError(ValueError):
    """A bad configuration file or value; the message names the file and key."""


def _auto_or_number(lo: float, hi: float):
    def check(v):
        if v == "auto":
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise ValueError(f'expected "auto" or a number in [{lo}, {hi}], got {v!r}')
        return float(v)
    return check


def _choice(*options):
    def check(v):
        if v not in options:
            raise ValueError(f"expected one of {list(options)}, got {v!r}")
        return v
    return check


def _number(lo: float, hi: float):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise ValueError(f"expected a number in [{lo}, {hi}], got {v!r}")
        return float(v)
    return check


def _gravity(v):
    if v == "auto":
        return v
    if (not isinstance(v, list) or len(v) != 3 or any(isinstance(x, bool) or not isinstance(x, (int, float))
                                                      for x in v)):
        raise ValueError(f'expected "auto" or [gx, gy, gz] in m/s^2, got {v!r}')
    norm = sum(float(x) ** 2 for x in v) ** 0.5
    if not 5.0 < norm < 15.0:
        raise ValueError(f"expected a gravity of about 9.81 m/s^2, got norm {norm:.3g}")
    return [float(x) for x in v]


def _sensor_id(v):
    if not isinstance(v, str) or not v or any(c in v for c in "/*$?# "):
        raise ValueError(f"expected a non-empty name without '/', '*', '$', '?', '#' or spaces, got {v!r}")
    return v


# Zenoh link protocols; those in _PORTED address HOST:PORT.
_PROTOCOLS = {"tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock"}
_PORTED = {"tcp", "udp", "tls", "quic", "ws"}


def check_endpoint(e) -> str:
    """A Zenoh endpoint `proto/address[?metadata][#config]`, checked as far as we can without opening it."""
    if not isinstance(e, str) or "/" not in e:
        raise ValueError(f'expected a Zenoh endpoint like "tcp/127.0.0.1:7447", got {e!r}')
    proto, address = e.split("/", 1)
    address = address.split("?", 1)[0].split("#", 1)[0]
    if proto not in _PROTOCOLS:
        raise ValueError(f"endpoint {e!r}: unknown protocol {proto!r}; expected one of {sorted(_PROTOCOLS)}")
    if proto in _PORTED:
        host, colon, port = address.rpartition(":")
        if not colon or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(f"endpoint {e!r}: expected {proto}/HOST:PORT with a port in 0-65535")
    elif not address:
        raise ValueError(f"endpoint {e!r}: expected {proto}/ADDRESS")
    return e


def _endpoints(v):
    if not isinstance(v, list):
        raise ValueError(f'expected a list of Zenoh endpoints like ["tcp/127.0.0.1:7447"], got {v!r}')
    return [check_endpoint(e) for e in v]


def _bool(v):
    if not isinstance(v, bool):
        raise ValueError(f"expected true or false, got {v!r}")
    return v


def _string(v):
    if not isinstance(v, str):
        raise ValueError(f"expected a string, got {v!r}")
    return v


def _source(v):
    if not isinstance(v, str) or not (v in ("auto", "freenect", "webcam") or
                                      v.startswith(("replay:", "openni2:", "freenect:", "webcam:", "video:"))):
        raise ValueError(f'expected "auto", "openni2:[URI]", "freenect[:INDEX]", "webcam[:/dev/videoN]", '
                         f'"video:PATH[?fps=F&loop=1]" or "replay:PATH[?speed=S&loop=1]", got {v!r}')
    return v


CHECKS = {
    "sensor": {"id": _sensor_id, "source": _source},
    "body": {"height": _auto_or_number(0.5, 2.6), "mass": _auto_or_number(5.0, 400.0),
             "sex": _choice("male", "female"), "inertia": _choice("de_leva", "cylinder")},
    "gravity": {"vector": _gravity},
    "detector": {"alpha": _number(0.5, 20.0), "online_alpha": _number(0.5, 20.0), "window": _number(1.0, 60.0)},
    "repair": {"horizon": _number(0.0, 10.0), "damping": _number(0.005, 10.0), "blend": _number(0.001, 5.0),
               "max_speed": _number(0.1, 100.0)},
    "zenoh": {"mode": _choice("peer", "client"), "listen": _endpoints, "connect": _endpoints,
              "multicast_scouting": _bool, "config_file": _string},
    "publish": {"congestion_control": _choice("drop", "block"),
                "priority": _choice("real_time", "interactive_high", "interactive_low", "data_high", "data",
                                    "data_low", "background"),
                "express": _bool, "status_period": _number(0.1, 60.0)},
    "logging": {"level": _choice("debug", "info", "warning", "error"), "format": _choice("auto", "json", "text")},
}


def merge(base: dict, update: dict, origin: str) -> dict:
    """`base` with `update`'s keys validated and applied; unknown sections or keys are errors."""
    out = copy.deepcopy(base)
    for section, values in update.items():
        if section not in CHECKS:
            raise ConfigError(f"{origin}: unknown section [{section}]; expected one of {sorted(CHECKS)}")
        if not isinstance(values, dict):
            raise ConfigError(f"{origin}: [{section}] must be a table")
        for key, value in values.items():
            if key not in CHECKS[section]:
                raise ConfigError(f"{origin}: unknown key {section}.{key}; expected one of "
                                  f"{sorted(CHECKS[section])}")
            try:
                out[section][key] = CHECKS[section][key](value)
            except ValueError as e:
                raise ConfigError(f"{origin}: {section}.{key}: {e}") from None
    return out


def from_environment(environ) -> dict:
    """Overrides from PHYSKEL_<SECTION>_<KEY> variables (values in TOML syntax; bare words are strings)."""
    out: dict = {}
    for name, text in environ.items():
        if not name.startswith(ENV_PREFIX) or name in DRIVER_VARIABLES:
            continue
        rest = name[len(ENV_PREFIX):].lower()
        section = next((s for s in CHECKS if rest.startswith(s + "_")), None)
        if section is None:
            raise ConfigError(f"{name}: unknown section; expected PHYSKEL_<{'|'.join(CHECKS).upper()}>_<KEY>")
        try:
            value = tomllib.loads(f"x = {text}")["x"]
        except tomllib.TOMLDecodeError:
            value = text
        out.setdefault(section, {})[rest[len(section) + 1:]] = value
    return out


def load(path: str | Path | None = None, overrides: dict | None = None, environ=None) -> dict:
    """Defaults, then the TOML file at `path`, then PHYSKEL_* environment variables (if `environ` is
    given), then `overrides` ({section: {key: value}}, from the command line)."""
    config = merge(DEFAULTS, {}, "defaults")
    if path is not None:
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except IsADirectoryError:
            raise ConfigError(f"{path}: is a directory, not a TOML file") from None
        except OSError as e:
            raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{path}: not valid TOML: {' '.join(str(e).split())}") from None
        except UnicodeDecodeError as e:
            raise ConfigError(f"{path}: not valid TOML: not UTF-8 text (byte {e.start})") from None
        layers = [(data, str(path))]
    else:
        layers = []
    if environ is not None:
        layers.append((from_environment(environ), "environment"))
    if overrides:
        layers.append((overrides, "command line"))
    explicit: set[str] = set()
    for data, origin in layers:
        config = merge(config, data, origin)
        explicit |= set(data.get("zenoh", {}) if isinstance(data.get("zenoh"), dict) else ())
    if config["zenoh"]["config_file"]:
        _adopt_zenoh_file(config["zenoh"], explicit)
    return config


# [zenoh] key -> (Zenoh config path, our check); taken from a config_file unless set explicitly
_ZENOH_FILE_KEYS = {"mode": ("mode", CHECKS["zenoh"]["mode"]),
                    "listen": ("listen/endpoints", _endpoints),
                    "connect": ("connect/endpoints", _endpoints),
                    "multicast_scouting": ("scouting/multicast/enabled", _bool)}


def _adopt_zenoh_file(zc: dict, explicit: set[str]) -> None:
    """Check [zenoh] config_file (Zenoh's JSON5) and copy into `zc` what it sets that `explicit` does not."""
    import json

    import zenoh

    path = zc["config_file"]
    if Path(path).is_dir():
        raise ConfigError(f"zenoh.config_file {path}: is a directory, not a Zenoh JSON5 file")
    try:
        file, default = zenoh.Config.from_file(path), zenoh.Config()
    except zenoh.ZError as e:
        raise ConfigError(f"zenoh.config_file {path}: {zenoh_message(e)}") from None
    mode = zc["mode"] if "mode" in explicit else json.loads(file.get_json("mode")) or zc["mode"]
    for key, (where, check) in _ZENOH_FILE_KEYS.items():
        text = file.get_json(where)
        if key in explicit or text == default.get_json(where):
            continue
        value = json.loads(text)
        if isinstance(value, dict):          # endpoints per mode: {"peer": [...], "router": [...]}
            value = value.get(mode)
        if value is None:
            continue
        try:
            zc[key] = check(value)
        except ValueError as e:
            raise ConfigError(f"zenoh.config_file {path}: {where}: {e}") from None


def zenoh_message(e: Exception) -> str:
    """A Zenoh error as one line, without the Rust source location it ends with."""
    text = re.sub(r" at /\S+?\.rs:\d+\.?", "", " ".join(str(e).split()))
    return text.rstrip(" .!") or type(e).__name__


def public_config(config: dict) -> dict:
    """`config` as other machines may see it (info, status): file paths reduced to their names."""
    out = copy.deepcopy(config)
    scheme, colon, rest = out["sensor"]["source"].partition(":")
    path, mark, query = rest.partition("?")
    if colon and "/" in path:                 # replay:PATH, video:PATH, webcam:/dev/videoN
        out["sensor"]["source"] = f"{scheme}:{Path(path).name}{mark}{query}"
    if out["zenoh"]["config_file"]:
        out["zenoh"]["config_file"] = Path(out["zenoh"]["config_file"]).name
    return out


def settings(config: dict):
    """The offline/online correction Settings a configuration asks for."""
    from physkel.dynamics.offline import Settings

    body, g = config["body"], config["gravity"]["vector"]
    return Settings(alpha=config["detector"]["alpha"],
                    height=None if body["height"] == "auto" else body["height"],
                    mass=None if body["mass"] == "auto" else body["mass"],
                    gravity=None if g == "auto" else tuple(g), sex=body["sex"], inertia=body["inertia"])


def online_settings(config: dict):
    """The online pipeline's settings a configuration asks for."""
    from physkel.dynamics.online import OnlineSettings

    body, g = config["body"], config["gravity"]["vector"]
    rc = config["repair"]
    return OnlineSettings(alpha=config["detector"]["online_alpha"], window=config["detector"]["window"],
                          horizon=rc["horizon"], damping=rc["damping"], blend=rc["blend"], v_max=rc["max_speed"],
                          height=None if body["height"] == "auto" else body["height"],
                          mass=None if body["mass"] == "auto" else body["mass"],
                          gravity=None if g == "auto" else tuple(g), sex=body["sex"], inertia=body["inertia"])
