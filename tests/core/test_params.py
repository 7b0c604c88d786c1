"""fusion.params.SPEC is the one parameter definition: the dataclass, the CLI flags, the
validation and the presets all follow it (the Blender side: tests/blender scenarios)."""
import argparse
import math
from dataclasses import fields

import pytest

from fusion import params as P
from fusion.cli_fuse import add_arguments, params_from_args
from fusion.engine import IMAGE_PARAMS, METHODS, REGISTRATION_MODES
from fusion.engine.evidence import Evidence
from fusion.errors import TakeError


def _parse(argv):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(["take", "-o", "f.csv"] + argv)


def _other_value(p):
    """A valid value of parameter ``p`` other than its default."""
    if p.type is bool:
        return not p.default
    if p.choices:
        return next(c for c in p.choice_ids if c != p.default)
    hi = p.max if p.max is not None else p.soft_max
    v = p.default + 1 if p.type is int else p.default * 0.5 + 0.01
    if hi is not None and v > hi:
        v = p.default - 1 if p.type is int else (p.default + (p.min or 0.0)) / 2
    if p.name == "rho":      # keeps sigma <= rho
        v = p.default + 1.0
    if v == p.default:       # 0.02 is its own image under x / 2 + 0.01
        v = p.default / 2
    assert v != p.default and p.error(v) is None, (p.name, v)
    return v


def test_dataclass_follows_the_spec():
    names = [f.name for f in fields(P.FusionParams)]
    assert names == [p.name for p in P.SPEC] + ["sensors", "overrides", "time_offsets"]
    d = P.FusionParams()
    for p in P.SPEC:
        assert getattr(d, p.name) == p.default and type(p.default) is p.type
        assert p.label and p.description, p.name
    assert len(P.BY_NAME) == len(P.SPEC), "duplicate parameter names"
    assert d.validate() is d


def test_engine_constants_come_from_the_spec():
    assert METHODS == ("robust", "paper", "average") and REGISTRATION_MODES == ("take", "frame")
    assert set(IMAGE_PARAMS) == {"normal_radius_m", "occlusion_window_px",
                                 "face_region_scale", "face_min_neighbors"}
    ev_defaults = {f.name: f.default for f in fields(Evidence) if f.name in IMAGE_PARAMS}
    assert ev_defaults == {n: P.DEFAULTS[n] for n in IMAGE_PARAMS}


@pytest.mark.parametrize("p", P.SPEC, ids=lambda p: p.name)
def test_every_parameter_has_a_working_flag(p):
    assert params_from_args(_parse([])) == P.FusionParams()
    v = _other_value(p)
    if p.type is bool:
        argv = [p.flag]
    else:
        argv = [p.flag, str(v)]
    got = getattr(params_from_args(_parse(argv)), p.name)
    assert got == v and type(got) is p.type, (p.flag, got, v)


def test_existing_flag_names_kept():
    flags = {p.flag for p in P.SPEC}
    for f in ("--method", "--sigma", "--face-gap-frames", "--registration", "--no-mirror-check",
              "--no-front-tracking", "--no-unmirror", "--front-max-turn-deg", "--tie-eps"):
        assert f in flags


@pytest.mark.parametrize("p", [p for p in P.SPEC if p.min is not None or p.max is not None
                               or p.gt is not None], ids=lambda p: p.name)
def test_range_errors_are_take_errors_naming_the_parameter(p):
    bad = []
    if p.gt is not None:
        bad.append(p.type(p.gt))
    if p.min is not None:
        bad.append(p.type(p.min - 1))
    if p.max is not None:
        bad.append(p.type(p.max + 1))
    for v in bad:
        kw = {p.name: v}
        if p.name == "sigma":
            kw["rho"] = 10.0
        with pytest.raises(TakeError, match=p.name):
            P.FusionParams(**kw).validate()


def test_other_validation_errors():
    with pytest.raises(TakeError, match="sigma <= rho"):
        P.FusionParams(sigma=2.0, rho=1.0).validate()
    with pytest.raises(TakeError, match="sigma is NaN"):
        P.FusionParams(sigma=math.nan).validate()
    with pytest.raises(TakeError, match="method must be one of: robust, paper, average"):
        P.FusionParams(method="best").validate()
    with pytest.raises(TakeError, match="registration must be one of"):
        P.FusionParams(registration="sometimes").validate()
    with pytest.raises(TakeError, match="face_gap_frames must be an integer"):
        P.FusionParams(face_gap_frames=2.5).validate()
    with pytest.raises(TakeError, match="mirror_check must be true or false"):
        P.FusionParams(mirror_check="no").validate()
    with pytest.raises(TakeError, match="3 non-collinear"):
        P.FusionParams(registration_min_joints=2).validate()
    # the engine's own entry point validates the same way
    from fusion.engine.core import _check
    with pytest.raises(TakeError, match="tie_eps must be >= 0"):
        _check(P.FusionParams(tie_eps=-1.0))
    with pytest.raises(TakeError, match="must be FusionParams"):
        _check({"sigma": 1.0})


def test_presets():
    for name, changes in P.PRESETS.items():
        values = P.preset_values(name)
        assert set(values) == set(P.DEFAULTS)
        assert all(values[k] == v for k, v in changes.items())
        P.FusionParams(**values).validate()
    with pytest.raises(TakeError, match="unknown preset 'fast'"):
        P.preset_values("fast")
    p = params_from_args(_parse(["--preset", "boxing"]))
    assert (p.sigma, p.rho, p.min_motion_m) == (1.6, 3.0, 0.01)
    # a flag given wins over the preset
    assert params_from_args(_parse(["--preset", "boxing", "--sigma", "1.3"])).sigma == 1.3
    assert P.preset_summary("default") == "the spec defaults"
    assert 1.6 in P.known_values("sigma") and 1.2 in P.known_values("sigma")
