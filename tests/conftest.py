"""Shared fixtures: the shipped models, loaded once, and their corners (tables take a second)."""

import functools
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
sys.path.insert(0, str(ROOT / "fmu_src"))

from suspension.corner import Corner  # noqa: E402
from suspension.model import load_model  # noqa: E402

MODEL_NAMES = ("swing_arm", "double_wishbone", "hmmwv_front")


@functools.lru_cache(maxsize=None)
def model(name):
    return load_model(MODELS / f"{name}.toml")


@functools.lru_cache(maxsize=None)
def _tables(name):
    return Corner(model(name)).tables


def corner(name, **kwargs):
    """A fresh corner of a shipped model (tables shared between calls)."""
    return Corner(model(name), tables=_tables(name), **kwargs)


@pytest.fixture(params=MODEL_NAMES)
def model_name(request):
    if not (MODELS / f"{request.param}.toml").exists():
        pytest.skip(f"models/{request.param}.toml is not there yet")
    return request.param


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """name -> Fmu (tests/fmu_helpers.py) for the three models, plus "double_wishbone.again" (a
    second build of the same model into another folder), built once per session for every test
    module (about 30 s: a steered model's travel x rack tables take several seconds)."""
    from fmu_helpers import unpack
    from suspension_fmu.build import build_fmu

    out = tmp_path_factory.mktemp("fmu_build")
    result = {}
    for name in MODEL_NAMES:
        fmu_file = build_fmu(MODELS / f"{name}.toml", out / "dist", progress=lambda *_: None)
        result[name] = unpack(fmu_file, out / "unzipped" / name)
    again = build_fmu(MODELS / "double_wishbone.toml", out / "again", progress=lambda *_: None)
    result["double_wishbone.again"] = unpack(again, out / "unzipped" / "again")
    return result
