"""firmware_configs/g1_29dof_localization.yaml and its validating loader."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization.config import (
    load_localization_config,
    localization_config_path,
    parse_localization_config,
)


@pytest.fixture(scope="module")
def raw():
    return yaml.safe_load(localization_config_path().read_text())


def test_shipped_config(monkeypatch):
    cfg = load_localization_config()
    assert cfg.robot_id == "unitree_g1_29dof_rev_1_0"
    assert (cfg.root.name, cfg.target.name) == ("pelvis", "hand")
    np.testing.assert_allclose(cfg.root.mount.pos_m, [-0.1, 0.0, 0.0])  # rear of the pelvis
    assert cfg.stream.host == "127.0.0.1" and cfg.stream.rate_hz == 100.0
    assert cfg.root.filter.accel_psd_m2_s3 != cfg.target.filter.accel_psd_m2_s3  # overrides
    assert cfg.root.filter.gate_chi2 == cfg.target.filter.gate_chi2  # shared defaults
    monkeypatch.setenv(cfg.stream.token_env, "abc")
    assert cfg.stream.token() == "abc"
    monkeypatch.setenv(cfg.stream.token_env, "")
    assert cfg.stream.token() is None


def _broken(raw, path, value):
    bad = copy.deepcopy(raw)
    node = bad
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return bad


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("stream", "hots"), "x", r"unknown key\(s\) hots in stream; valid:"),
        (("filter", "gate"), 1.0, r"unknown key\(s\) gate in filter; valid: accel_psd"),
        (("trackers", 0, "filter", "psd"), 1.0, r"trackers\[0\] \(pelvis\).filter"),
        (("trackers", 1, "colour"), "red", r"unknown key\(s\) colour in trackers\[1\] \(hand\)"),
        (("stream", "clock_sync"), "ntp", "clock_sync = ntp: must be one of"),
        (("stream", "port"), 70000, "stream.port = 70000"),
        (("trackers", 0, "mount_pos_m"), [0.1, 0.0], r"mount_pos_m: expected a list of 3"),
        (("trackers", 0, "mount_quat_wxyz"), [1, 1, 0, 0], "unit quaternion"),
        (("trackers", 1, "role"), "root", "all have role 'root'"),
        (("filter", "stale_after_s"), -1.0, "filter.stale_after_s = -1.0: must be > 0"),
        (("calibration", "samples"), 0, "calibration.samples = 0"),
        (("emulator", "outlier_prob"), 2.0, "outlier_prob"),
    ],
)
def test_errors_name_the_key(raw, path, value, message):
    with pytest.raises(ConfigError, match=message):
        parse_localization_config(_broken(raw, path, value), source="test.yaml")


def test_missing_keys_and_versions(raw):
    bad = copy.deepcopy(raw)
    del bad["filter"]["pos_noise_m"]
    with pytest.raises(ConfigError, match="filter.pos_noise_m is missing"):
        parse_localization_config(bad, source="t.yaml")
    with pytest.raises(ConfigError, match="schema_version = 2"):
        parse_localization_config({**raw, "schema_version": 2}, source="t.yaml")
    with pytest.raises(ConfigError, match="no localisation config 'nope'"):
        load_localization_config("nope")
