"""Every bundled sample stage is valid USD (all of UsdValidation's validators) and bakes."""

from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdValidation

import usdbtf
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings

STAGES = sorted((Path(__file__).resolve().parent.parent / "sample_stages").glob("*.usda"))


@pytest.fixture(scope="module")
def context():
    return UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())


@pytest.mark.parametrize("stage_path", STAGES, ids=[p.stem for p in STAGES])
def test_sample_stage_is_valid_usd(context, stage_path):
    errors = context.Validate(Usd.Stage.Open(str(stage_path)))
    assert [f"{e.GetName()}: {e.GetMessage()}" for e in errors] == []


@pytest.mark.parametrize("stage_path", STAGES, ids=[p.stem for p in STAGES])
def test_sample_stage_bakes(tmp_path, stage_path):
    out = tmp_path / f"{stage_path.stem}_btf.usda"
    usdbtf.bake(
        str(stage_path),
        out,
        BakeSettings(directions=grid_directions(2, 4), resolution=(8, 8), spp=2, network_points=2048, alpha_rays=16),
    )
    btf = usdbtf.open_btf(out)
    images = np.array([btf.image(o, i) for o in range(8) for i in range(8)])
    assert np.all(np.isfinite(images)) and images.min() >= 0.0
    assert images.max() > 0.0  # something is lit (glossy highlights may exceed 1: no upper bound)
