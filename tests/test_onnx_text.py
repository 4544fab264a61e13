"""Text prompts: a stand-in Grounding DINO export (X-AnyLabeling's interface) and a word-level
tokenizer.json turn a phrase into a box; nothing found is a clear ModelError."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")
pytest.importorskip("tokenizers")

import onnx_graphs as og  # noqa: E402
from sago_core.errors import ModelError, PromptError  # noqa: E402
from sago_core.segmenters.onnx import describe_models, load_text_detector, text_to_box  # noqa: E402
from sago_core.segmenters.onnx.grounding import caption, text_masks  # noqa: E402


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return og.make_folder(tmp_path_factory.mktemp("dino"), "grounding-dino")


@pytest.mark.parametrize("h,w", [(300, 500), (500, 300)])
def test_phrase_becomes_a_box_in_view_pixels(folder, h, w):
    rgb = np.full((h, w, 3), 0.4, np.float32)
    box = text_to_box(folder, rgb, "Red mug")
    cx, cy, bw, bh = og.DINO_BOX
    np.testing.assert_allclose(box, [(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h], atol=1e-3)


def test_detector_inputs_follow_the_export(folder):
    det = load_text_detector(folder)
    fed = {}
    real_run = det.graph.session.run

    def run(names, feeds):
        fed.update(feeds)
        return real_run(names, feeds)

    det.graph.session = type("S", (), {"run": staticmethod(run)})()
    text_to_box(det, np.zeros((600, 400, 3), np.uint8), "red mug")
    assert fed["img"].shape == (1, 3, 1200, 800)  # short side 800 (long side under 1333)
    np.testing.assert_array_equal(fed["input_ids"], [[101, 2417, 14757, 1012, 102]])
    assert fed["attention_mask"].dtype == bool and fed["attention_mask"].all()
    assert fed["text_token_mask"].shape == (1, 5, 5) and fed["text_token_mask"].dtype == bool
    np.testing.assert_array_equal(fed["position_ids"], [[0, 0, 1, 2, 0]])


def test_nothing_found_is_a_model_error(folder):
    with pytest.raises(ModelError, match="no 'blue cup' found"):
        text_to_box(folder, np.zeros((100, 100, 3), np.float32), "blue cup")


def test_empty_phrase_is_a_prompt_error(folder):
    with pytest.raises(PromptError):
        text_to_box(folder, np.zeros((100, 100, 3), np.float32), "  ")


def test_missing_tokenizer_is_named(tmp_path):
    og.grounding_dino(tmp_path / "gdino.onnx")
    with pytest.raises(ModelError, match="tokenizer.json"):
        load_text_detector(tmp_path)


def test_folder_without_detector(tmp_path):
    og.bert_tokenizer(tmp_path / "tokenizer.json")
    og.sam2_encoder(tmp_path / "enc.onnx")
    with pytest.raises(ModelError, match="grounding-dino"):
        load_text_detector(tmp_path)


def test_text_masks_are_phrase_wise():
    att, pos = text_masks(np.array([101, 5, 6, 1012, 7, 1012, 102]), {101, 102, 1012})
    np.testing.assert_array_equal(pos, [0, 0, 1, 2, 0, 1, 0])
    assert att[1, 2] and att[2, 3] and not att[1, 4] and not att[0, 1]
    assert att[4, 5] and att[6, 6]


def test_caption_is_lower_case_with_a_period():
    assert caption(" Red Mug ") == "red mug."
    assert caption("a cat.") == "a cat."


def test_describe_models_says_text_prompts_are_available(folder):
    assert "text prompts: yes" in describe_models(folder)
