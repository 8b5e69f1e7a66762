"""The pipeline registry of posemodels.base: one contract for building a model and for its default data cut."""

from __future__ import annotations

import pytest

from posemodels.base import MODELS, build_model, default_data_config

CONFIGS = {"g2l": {"width": "small", "sphere": False, "keypoints": "fps4"}, "pointposenet": {"width": "small"},
           "fsnet": {"widths": "tiny", "classes": ["can", "mug"]}}


@pytest.mark.parametrize("name", sorted(MODELS))
def test_default_data_config_is_the_models_own_without_building_one(name, monkeypatch):
    model = build_model(name, {"num_classes": 2, **CONFIGS[name]})
    expected = model.default_data_config()
    import importlib

    module = importlib.import_module(MODELS[name])
    monkeypatch.setattr(module, "build_model", lambda config: pytest.fail("a model was built"))
    assert default_data_config(name, CONFIGS[name]) == expected


def test_the_data_cut_follows_the_config():
    assert default_data_config("g2l", {"sphere": False}).sphere is False
    assert default_data_config("fsnet", {"classes": ["can"]}).categories == ("can",)


def test_unknown_pipeline_and_keys_are_refused_by_name():
    with pytest.raises(ValueError, match="unknown pose model 'nope'"):
        default_data_config("nope", {})
    with pytest.raises(ValueError, match="widht"):
        default_data_config("g2l", {"widht": "small"})
