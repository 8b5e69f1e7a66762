"""Model zoo: export to fp16 with a card, zoo:NAME wherever a run goes, stages, size limits, shipped cards."""

from __future__ import annotations

import json

import pytest
import torch

from posemodels import zoo
from posemodels.predict import predict
from posemodels.train import TrainConfig, load_checkpoint, train
from tests.posemodels.test_data import smoke_root  # noqa: F401  (session fixture)


@pytest.fixture()
def tmp_zoo(tmp_path, monkeypatch):
    d = tmp_path / "zoo"
    monkeypatch.setattr(zoo, "ZOO_DIR", d)
    return d


def _run(root, out, epochs=1, init_from=None):
    return train("g2l", root, out, model_config={"width": "small"}, progress=False, log=lambda s: None,
                 init_from=init_from, train_config=TrainConfig(epochs=epochs, batch_size=8, lr=3e-3, threads=1))


def test_zoo_round_trip_stages_and_predict(smoke_root, tmp_path, tmp_zoo, capsys):  # noqa: F811
    res = _run(smoke_root, tmp_path / "run")
    card_path = zoo.add(res.run_dir, "tiny_g2l", data={"command": "s2r generate smoke --out D", "seed": 0},
                        command="s2r train g2l --data D --out R --epochs 1", scores={"add_s": 0.1})
    card = json.loads(card_path.read_text())
    assert card["pipeline"] == "g2l" and card["weights"]["dtype"] == "fp16" and len(card["stages"]) == 1
    assert card["training"]["epochs"] == 1 and card["data"]["seed"] == 0 and "commit" in card["data"]
    assert zoo.names() == ["tiny_g2l"] and zoo.zoo_bytes() == card["weights"]["bytes"] < zoo.MAX_FILE_BYTES

    raw = torch.load(tmp_zoo / "tiny_g2l.pt", weights_only=True)
    assert {v.dtype for v in raw["model"].values() if v.is_floating_point()} == {torch.float16}
    assert "optimizer" not in raw and "torch_rng" not in raw
    ck = load_checkpoint("zoo:tiny_g2l")  # fp32 again, weights equal to the run's within fp16 rounding
    full = load_checkpoint(res.run_dir / "last.pt")
    for k, v in full["model"].items():
        if v.is_floating_point():
            assert ck["model"][k].dtype == torch.float32
            assert torch.allclose(ck["model"][k], v, rtol=2e-3, atol=1e-4), k

    est_zoo = predict("zoo:tiny_g2l", smoke_root, "train")
    est_run = predict(res.run_dir / "last.pt", smoke_root, "train")
    assert len(est_zoo) == len(est_run) > 0

    # a later stage continues from the zoo model and is appended to its card
    res2 = _run(smoke_root, tmp_path / "run2", epochs=1, init_from="zoo:tiny_g2l")
    zoo.add(res2.run_dir, "tiny_g2l", data={"command": "s2r generate smoke --out D", "seed": 0},
            command="s2r train g2l --init-from zoo:tiny_g2l ...")
    card = zoo.read_card("tiny_g2l")
    assert len(card["stages"]) == 2 and card["stages"][1]["command"].startswith("s2r train g2l --init-from zoo:")

    from posemodels.commands import main as s2r

    assert s2r(["zoo", "list"]) == 0
    out = capsys.readouterr().out
    assert "zoo:tiny_g2l  (g2l, fp16" in out and "stages: 2" in out


def test_zoo_errors_name_what_is_wrong(tmp_zoo, tmp_path):
    with pytest.raises(ValueError, match=r"no zoo model named 'nope'; the zoo has no models \(s2r zoo list\)"):
        load_checkpoint("zoo:nope")
    with pytest.raises(ValueError, match="zoo name 'a/b': use letters, digits"):
        zoo.add(tmp_path, "a/b", data={}, command="x")
    with pytest.raises(ValueError, match=r"dtype='fp8': allowed \['fp16', 'bf16'\]"):
        zoo.add(tmp_path, "ok", data={}, command="x", dtype="fp8")


def test_shipped_zoo_respects_the_size_limits_and_cards_are_complete():
    total = 0
    for card in zoo.cards():
        p = zoo.zoo_path(card["name"])
        assert p.stat().st_size <= zoo.MAX_FILE_BYTES and card["weights"]["bytes"] == p.stat().st_size
        for key in ("command", "epochs", "wall_s", "precision", "machine"):
            assert key in card["training"], (card["name"], key)
        assert card["data"].get("command") and card["data"].get("commit") and card["scores"], card["name"]
        total += p.stat().st_size
    assert total <= zoo.MAX_ZOO_BYTES


def _rescoreable() -> list[str]:
    out = []
    for card in zoo.cards():
        h = card.get("heldout") or {}
        if h.get("command", "").startswith("s2r generate ") and h.get("protocol") in ("add", "nocs"):
            out.append(card["name"])
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", _rescoreable() or ["(no re-scoreable zoo model)"])
def test_zoo_model_rescores_as_its_card_says(name, tmp_path, monkeypatch):
    """Regenerate the card's held-out split with its own command, predict, score with s2r evaluate: the card's
    ADD(-S) accuracy within 3 points (CPU differences may flip an instance or two; the data are bitwise the same)."""
    import os
    import shlex

    from posemodels.commands import main as s2r
    from posemodels.predict import write_results

    if name.startswith("("):
        pytest.skip("the zoo has no model with a held-out command to re-score")
    card = zoo.read_card(name)
    h = card["heldout"]
    if "${BOP_PATH}" in h["command"] + json.dumps(card["data"]) and not (
            os.environ.get("BOP_PATH") and os.path.isdir(os.environ["BOP_PATH"])):
        pytest.skip(f"zoo:{name} needs BOP datasets under $BOP_PATH, which is not there")
    data = tmp_path / "data"
    argv = [a.replace("DIR", str(data)).replace("DEMO", str(data)) for a in shlex.split(h["command"])[1:]]
    assert s2r([*argv, "--quiet"]) == 0
    est = predict(f"zoo:{name}", data, h.get("split", "test"), boxes=h.get("boxes", "gt"))
    ext = "json" if h["protocol"] == "nocs" else "csv"
    csv = tmp_path / f"{name.replace('_', '-')}_data-{h.get('split', 'test')}.{ext}"
    write_results(est, csv)
    quiet = [] if h["protocol"] == "nocs" else ["--quiet"]
    assert s2r(["evaluate", h["protocol"], str(data), str(csv), "--split", h.get("split", "test"), "--out",
                str(tmp_path / "eval"), *quiet]) == 0
    got = json.loads((tmp_path / "eval" / "scores.json").read_text())
    if h["protocol"] == "nocs":
        assert got["corrected"]["gt_count"] == card["scores"]["corrected"]["gt_count"]
        for key in ("nocs_mAP_iou50", "nocs_mAP_10deg5cm"):
            assert abs(got[key] - card["scores"][key]) <= 0.03, (key, got[key], card["scores"][key])
        return
    assert got["instances"] == card["scores"]["instances"]
    assert abs(got["add_s_accuracy"] - card["scores"]["add_s_accuracy"]) <= 0.03, (got, card["scores"])


def test_card_scores_print_numbers_headlines_and_name_the_rest():
    from posemodels.zoo import _format_scores

    lines = _format_scores({"add_s_accuracy": 0.5, "accuracy": {"iou50": 0.75, "10deg5cm": 0.25},
                            "per_object": {"1": {"add_s_accuracy": 1.0, "instances": 3}},
                            "accuracy_per_category": {"mug": {"iou50": 0.5, "n": 2}},
                            "per_visibility_band": [{"band": "0.0-0.1", "n": 0}], "corrected": {"mAP": {}, "x": "y"}})
    assert lines == ["  accuracy: iou50 0.75, 10deg5cm 0.25", "  accuracy_per_category (iou50): mug: 0.5",
                     "  add_s_accuracy: 0.5", "  per_object (add_s_accuracy): 1: 1",
                     "  also in the card: corrected, per_visibility_band (s2r zoo list --json)"]
