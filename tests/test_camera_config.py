"""The [camera] table: impossible values are refused when the configuration loads."""

from __future__ import annotations

import math

import pytest

from pneurob.agents.camera.config import CameraConfig
from pneurob.blackboard.config import check_table
from pneurob.system.config import ConfigError, config_from_dict


def test_defaults_and_the_test_configs_are_valid() -> None:
    assert check_table(CameraConfig(), "camera") == CameraConfig()
    check_table(CameraConfig(image_width=320, image_height=240, reconnect_interval_s=0.05),
                "camera")


@pytest.mark.parametrize(("key", "value"), [
    ("hfov_deg", -5.0), ("hfov_deg", 0.0), ("hfov_deg", 180.0), ("hfov_deg", math.nan),
    ("image_width", 0), ("image_height", -480),
    ("pan_limit_deg", 0.0), ("tilt_limit_deg", -25.0),
    ("pan_max_speed_dps", 0.0), ("tilt_max_speed_dps", math.inf),
    ("loop_hz", 0.0), ("frame_publish_hz", -1.0),
    ("ack_timeout_s", 0.0), ("inquiry_timeout_s", -0.5), ("reconnect_interval_s", 0.0),
    ("ball_diameter_m", 0.0), ("focal_px", -1.0), ("sigma_distance_floor_m", 0.0),
    ("address", 0), ("address", 8), ("pan_speed_max", 0x19), ("tilt_speed_max", 0),
    ("search_speed", 0), ("median_ksize", 4), ("lost_frames", 0), ("lock_frames", 0),
    ("hue_adapt_rate", 1.5), ("min_fill", -0.1), ("sat_min", 256), ("jpeg_quality", 101),
    ("hue_center", 180.0), ("hue_halfwidth", 30.0), ("search_pan_deg", []),
    ("search_pan_deg", [0.0, 120.0]), ("search_tilt_deg", -40.0),
])
def test_impossible_value_names_the_key(key: str, value) -> None:
    with pytest.raises(ConfigError, match=rf"^camera.toml: camera\.{key}: ") as info:
        config_from_dict({"camera": {key: value}}, "camera.toml")
    assert "\n" not in str(info.value)
