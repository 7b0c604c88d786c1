"""The fuse command exposes every tolerance and builds FusionParams from its flags."""
import argparse
from dataclasses import fields

import pytest

from fusion.cli_fuse import add_arguments, params_from_args
from fusion.params import FusionParams


def _parse(argv):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(argv)


def test_every_parameter_has_a_flag():
    a = _parse(["take", "-o", "f.csv"])
    missing = [f.name for f in fields(FusionParams)
               if f.name not in ("sensors", "overrides") and not hasattr(a, f.name)]
    assert missing == []
    assert params_from_args(a) == FusionParams()


def test_flags_to_params():
    a = _parse(["take", "-o", "f.csv", "--method", "average", "--sigma", "1.5", "--rho", "3",
                "--face-gap-frames", "4", "--registration", "frame", "--sensors", "a, b",
                "--occlusion-tol-m", "0.2", "--preset", "boxing"])
    p = params_from_args(a)
    assert (p.method, p.sigma, p.rho, p.face_gap_frames, p.registration, p.sensors,
            p.occlusion_tol_m, p.min_motion_m) == ("average", 1.5, 3.0, 4, "frame",
                                                   ("a", "b"), 0.2, 0.01)


def test_switch_flags_to_params():
    p = params_from_args(_parse(["take", "-o", "f.csv", "--no-front-tracking", "--no-unmirror",
                                 "--no-mirror-check", "--front-max-turn-deg", "45"]))
    assert (p.front_tracking, p.unmirror_last_resort, p.mirror_check,
            p.front_max_turn_deg) == (False, False, False, 45.0)


def test_bad_flag_value():
    with pytest.raises(SystemExit):
        _parse(["take", "-o", "f.csv", "--sigma", "abc"])
