"""Every bundled sample stage passes all of UsdValidation's validators."""

from pathlib import Path

import pytest
from pxr import Usd, UsdValidation

STAGES = sorted((Path(__file__).resolve().parent.parent / "sample_stages").glob("*.usda"))


@pytest.fixture(scope="module")
def context():
    return UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())


@pytest.mark.parametrize("stage_path", STAGES, ids=[p.stem for p in STAGES])
def test_sample_stage_is_valid_usd(context, stage_path):
    errors = context.Validate(Usd.Stage.Open(str(stage_path)))
    assert [f"{e.GetName()}: {e.GetMessage()}" for e in errors] == []
